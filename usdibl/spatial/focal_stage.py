"""Run the focal stage: capture -> radiance samples -> focal volume -> lights -> USD layers.

``run_focal(capture, OUT)`` writes

- ``OUT/volume.vdb``: the focal volume (grids radiance, count, variance, log_luminance_variance);
- ``OUT/volume.usda``: a UsdVol Volume ``/World/FocalVolume`` whose fields read that file
  (:func:`usdibl.usd.vol.define_focal_volume`);
- ``OUT/lights.usda``: the extracted lights under ``/World/Lighting/Extracted/Light_<n>``
  (:func:`usdibl.usd.lights_layer.write_lights_layer`);
- ``OUT/lights/Light_<n>.exr``: each RectLight's float32 radiance texture.

Outputs go to a hidden staging folder beside OUT and are moved into place only when all of
them exist and both layers pass UsdValidation, so a failure leaves OUT as it was; stale
staging folders of crashed runs are removed by the next run. A rerun on the same inputs writes
the same bytes (no timings or temporary names in any file).

Grid planning
-------------
- bounds: given, or where the rays reach (:func:`bounds_from_rays` with ``max_distance``: every
  probe position and every point ``max_distance`` along every ray), so the volume covers the
  room around the capture region out to that distance;
- voxel size: given, or the footprint of one panorama pixel at ``footprint_distance``
  (:func:`voxel_size_from_footprint`; width = lat-long width, or pi x ball radius in pixels for
  a mirror ball, whose centre pixel spans 2 / radius radians, divided by the stride);
- capped by memory: the kernel's exact estimate (touched bricks x threads) plus the dense window
  the light extraction may hold (48 bytes per voxel of the grid, an upper bound); while it
  exceeds the budget the voxel grows by the cube root of the excess.

References
----------
Unger, J. et al. (2013). Spatially varying image based lighting using HDR-video. Computers &
Graphics 37(7), 923-934.
"""
from __future__ import annotations

import hashlib
import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from pxr import Usd

from ..capture.frames import write_exr
from ..capture.manifest import Capture
from ..errors import CaptureError, FrameError, VolumeError
from ..usd.lights_layer import LightPrimSpec, light_prim_name, write_lights_layer
from ..usd.stage import Provenance, file_digest, new_stage, save_stage
from ..usd.validate import require_valid
from ..usd.vol import FOCAL_VOLUME_FIELDS, define_focal_volume, focal_volume_parameters
from .focal_volume import (
    FocalVolume,
    GridSpec,
    bounds_from_rays,
    build_focal_volume,
    estimate_focal_memory,
    voxel_size_from_footprint,
    write_focal_volume_vdb,
)
from .lights import ExtractedLight, LightExtraction, LightSettings, extract_lights
from .radiance_samples import RadianceSamples, radiance_samples

__all__ = ["FocalSettings", "FocalResult", "GridPlan", "plan_grid", "panorama_width", "run_focal",
           "VOLUME_VDB", "VOLUME_LAYER", "LIGHTS_LAYER", "LIGHTS_DIR", "VOLUME_PRIM"]

log = logging.getLogger(__name__)

VOLUME_VDB = "volume.vdb"
VOLUME_LAYER = "volume.usda"
LIGHTS_LAYER = "lights.usda"
LIGHTS_DIR = "lights"
VOLUME_PRIM = "/World/FocalVolume"
_BYTES_PER_DENSE_VOXEL = 48   # light extraction: 7 float32 / int32 fields per voxel of its window + labels


@dataclass(frozen=True)
class FocalSettings:
    """Parameters of :func:`run_focal`.

    Attributes
    ----------
    voxel_size : float, optional
        Voxel edge, metres (default: the pixel footprint at ``footprint_distance``).
    bounds : ((3,), (3,)), optional
        Grid bounds (min, max), metres (default: where the rays reach within ``max_distance``).
    max_distance : float
        How far along each ray the automatic bounds reach, metres.
    footprint_distance : float
        Distance at which a voxel matches one (strided) panorama pixel, metres.
    stride : int
        Use every stride-th pixel in each image axis.
    threads : int, optional
        Kernel threads (default: all usable CPUs).
    max_bytes : int, optional
        Memory budget of the volume (default: half the available memory).
    pixel_policy, working_space : str
        As in :func:`radiance_samples`.
    lights : LightSettings
    light_encoding : {"normalized", "radiance"}
        RectLight textures: "normalized" (default) writes the radiance divided by its mean RGB
        and the mean in intensity x color (every consumer gets at least the mean radiance;
        :func:`usdibl.usd.lux.normalized_light_texture`); "radiance" writes the radiance itself
        with intensity 1, color 1 (consumers that drop RectLight textures get almost nothing).
    """

    voxel_size: float | None = None
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_distance: float = 3.0
    footprint_distance: float = 2.0
    stride: int = 1
    threads: int | None = None
    max_bytes: int | None = None
    pixel_policy: str = "keep-negative"
    working_space: str = "lin_rec709_scene"
    lights: LightSettings = field(default_factory=LightSettings)
    light_encoding: str = "normalized"

    def __post_init__(self) -> None:
        if self.light_encoding not in LIGHT_ENCODINGS:
            raise VolumeError(f"light encoding must be one of {', '.join(LIGHT_ENCODINGS)}, got "
                              f"{self.light_encoding!r}")
        if self.voxel_size is not None and not (math.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise VolumeError(f"voxel size must be finite and > 0 (metres), got {self.voxel_size!r}")
        for name in ("max_distance", "footprint_distance"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise VolumeError(f"{name.replace('_', ' ')} must be finite and > 0 (metres), got {v!r}")
        if int(self.stride) < 1:
            raise VolumeError(f"stride must be >= 1, got {self.stride!r}")
        if self.threads is not None and int(self.threads) < 1:
            raise VolumeError(f"threads must be >= 1, got {self.threads!r}")
        if self.max_bytes is not None and int(self.max_bytes) < 1:
            raise VolumeError(f"max_bytes must be >= 1, got {self.max_bytes!r}")
        if self.bounds is not None:
            lo, hi = (np.asarray(b, dtype=np.float64).reshape(-1) for b in self.bounds)
            if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                raise VolumeError(f"bounds must be two finite (x, y, z) corners, got {self.bounds!r}")
            if np.any(hi <= lo):
                raise VolumeError(f"bounds must have max > min on every axis, got {lo.tolist()} .. {hi.tolist()}")
            object.__setattr__(self, "bounds", (tuple(lo.tolist()), tuple(hi.tolist())))

    def as_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "lights"}
        out["bounds"] = None if self.bounds is None else [list(self.bounds[0]), list(self.bounds[1])]
        out["lights"] = self.lights.as_dict()
        return out


#: How RectLight textures are written (:class:`FocalSettings` ``light_encoding``).
LIGHT_ENCODINGS = ("normalized", "radiance")


def light_texture_encoding(texture: Any, encoding: str) -> tuple[np.ndarray, np.ndarray | None]:
    """The pixels to write for a RectLight's radiance texture and the scale its prim carries."""
    from ..usd.lux import normalized_light_texture

    if encoding == "radiance":
        return np.asarray(texture, dtype=np.float32), None
    return normalized_light_texture(texture)


#: Most rays one focal-volume task on a Dask cluster traces (``frames_per_task`` default: all
#: frames in one batch up to this many rays; a task holds about 40 bytes per ray).
RAYS_PER_TASK = 1 << 24
#: Slab width (voxel columns along x) of a focal-volume task on a Dask cluster.
SLAB_VOXELS = 32


@dataclass(frozen=True)
class GridPlan:
    """The grid :func:`plan_grid` chose and why."""

    grid: GridSpec
    decisions: Mapping[str, Any]


@dataclass(frozen=True)
class FocalResult:
    out: Path
    volume_vdb: Path
    volume_layer: Path
    lights_layer: Path
    textures: tuple[Path, ...]
    grid: GridSpec
    extraction: LightExtraction
    sample_count: int
    voxels: int
    timings: Mapping[str, float]
    wall_seconds: float
    summary: str
    volume_built: str = "in this process"
    light_texture_scales: tuple = ()   # per light: the RGB its RectLight prim carries (None: none)


def panorama_width(capture: Capture) -> float:
    """Equivalent lat-long width of the capture's probe images, pixels.

    Lat-long: the image width. Mirror ball: pi x radius_px (its equal-area map puts 4 pi sr on
    pi r^2 pixels; the centre pixel spans 2 / r radians, a lat-long pixel 2 pi / W).
    """
    probe = capture.probe
    if probe.projection == "mirrorball":
        return math.pi * float(probe.mirrorball.radius_px)
    import OpenImageIO as oiio

    path = probe.images[0]
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FrameError(f"{path}: cannot read ({oiio.geterror()})")
    try:
        return float(inp.spec().width)
    finally:
        inp.close()


def _available_memory() -> int:
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 8 << 30


def plan_grid(samples: RadianceSamples, width_px: float, settings: FocalSettings) -> GridPlan:
    """Bounds and voxel size for a capture's samples (see the module notes).

    Parameters
    ----------
    samples : RadianceSamples
    width_px : float
        Equivalent lat-long width of the panoramas (:func:`panorama_width`), before the stride.
    settings : FocalSettings

    Raises
    ------
    VolumeError
        No valid ray, or no voxel size within 8 doublings fits the memory budget.
    """
    if settings.bounds is not None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in settings.bounds)
        bounds_from = "given"
    else:
        lo, hi = bounds_from_rays(samples.origins, samples.dirs, max_distance=settings.max_distance)
        bounds_from = f"ray reach within {settings.max_distance:g} m"
    if settings.voxel_size is not None:
        h = float(settings.voxel_size)
        voxel_from = "given"
    else:
        w_eff = max(float(width_px) / settings.stride, 1.0)
        h = voxel_size_from_footprint(max(1, int(round(w_eff))), settings.footprint_distance)
        voxel_from = (f"pixel footprint of a {w_eff:.0f}-pixel-wide panorama at {settings.footprint_distance:g} m")
    budget = int(settings.max_bytes) if settings.max_bytes is not None else _available_memory() // 2
    budget_from = "given" if settings.max_bytes is not None else "half the available memory"
    threads = settings.threads
    grown = 0
    while True:
        grid = GridSpec.from_bounds(lo, hi, h)
        est = estimate_focal_memory(samples.origins, samples.dirs, grid, threads=threads, exact=True)
        need = int(est["estimate_bytes"]) + _BYTES_PER_DENSE_VOXEL * grid.voxel_count
        if need <= budget:
            break
        if grown >= 8:
            raise VolumeError(f"focal volume needs {need / 2**20:.0f} MiB even at voxel size {h:.4g} m "
                              f"(budget {budget / 2**20:.0f} MiB); give --bounds or a larger --voxel-size")
        h *= max((need / budget) ** (1.0 / 3.0), 1.01) * 1.02
        grown += 1
    if grown:
        log.warning("voxel size raised to %.4g m to fit the memory budget (%d MiB)", h, budget >> 20)
    decisions = {"bounds_from": bounds_from, "voxel_from": voxel_from, "voxel_size": grid.voxel_size,
                 "dims": list(grid.dims), "bounds_min": list(grid.bounds_min), "bounds_max": list(grid.bounds_max),
                 "memory_estimate_bytes": need, "memory_budget": budget_from, "voxel_grown_for_memory": grown}
    if settings.max_bytes is not None:
        decisions["memory_budget_bytes"] = budget
    return GridPlan(grid, decisions)


def _clean_stale(out: Path) -> None:
    for p in out.parent.glob(f".{out.name}.partial-*"):
        shutil.rmtree(p, ignore_errors=True)


def _install(staging: Path, out: Path) -> None:
    """Move the staged outputs into OUT: the volume and textures first, the lights layer last."""
    out.mkdir(parents=True, exist_ok=True)
    src_tex, dst_tex = staging / LIGHTS_DIR, out / LIGHTS_DIR
    old = None
    if dst_tex.exists():
        old = out / f".{LIGHTS_DIR}.old-{os.getpid()}"
        os.replace(dst_tex, old)
    os.replace(src_tex, dst_tex)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    for name in (VOLUME_VDB, VOLUME_LAYER, LIGHTS_LAYER):
        os.replace(staging / name, out / name)
    shutil.rmtree(staging, ignore_errors=True)


def _light_spec(light: ExtractedLight, texture: str | None) -> LightPrimSpec:
    custom = {"shape": light.shape, "radiance": [round(float(c), 6) for c in light.radiance],
              "residuals": {k: round(float(v), 6) for k, v in sorted(light.residuals.items())},
              "flags": list(light.flags), "merged_seeds": [list(s) for s in light.merged_seeds],
              "region_voxels": int(light.region_voxels), "cone_axis": [round(float(c), 6) for c in light.cone_axis]}
    return LightPrimSpec(shape=light.shape, world_from_light=light.world_from_light, width=light.width,
                         height=light.height, radius=light.radius, texture=texture, radiance=light.radiance,
                         seed=light.seed, threshold=light.threshold, eigenvalues=light.eigenvalues,
                         sample_count=light.sample_count, energy_share=light.energy_share,
                         fit_residual=light.fit_residual, custom=custom)


def _frames_digest(capture: Capture) -> str:
    h = hashlib.blake2b(digest_size=16)
    for p in capture.probe.images:
        h.update(file_digest(p).encode())
    return f"{len(capture.probe.images)} frames blake2b:{h.hexdigest()}"


def _write_volume_layer(path: Path, volume: FocalVolume, stride: int, prov: Provenance, capture: Capture) -> None:
    stage = new_stage(default_prim="World", provenance=prov, up_axis=capture.up_axis,
                      meters_per_unit=capture.meters_per_unit)
    define_focal_volume(stage, VOLUME_PRIM, f"./{VOLUME_VDB}", FOCAL_VOLUME_FIELDS,
                        focal_volume_parameters(volume, ray_stride=stride), layer_path=path)
    save_stage(stage, path)
    require_valid(Usd.Stage.Open(str(path)), str(path))


def check_stage_inputs(capture: Capture, out_dir: str | os.PathLike) -> Path:
    """Every probe frame exists and OUT is a folder (or absent): the resolved OUT.

    Raises
    ------
    FrameError
        A frame is missing (named, with how many more).
    CaptureError
        OUT exists and is not a folder.
    """
    out = Path(out_dir).resolve()
    missing = [p for p in capture.probe.images if not p.is_file()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise FrameError(f"{missing[0]}: frame not found{more} (capture {capture.path})")
    if out.exists() and not out.is_dir():
        raise CaptureError(f"{out}: output exists and is not a folder")
    return out


def run_focal(capture: Capture, out_dir: str | os.PathLike, settings: FocalSettings = FocalSettings(), *,
              command: str = "usdibl focal", scheduler: Any = None,
              frames_per_task: int | None = None, slab_voxels: int | None = None) -> FocalResult:
    """Run the focal stage and write OUT/volume.vdb, volume.usda, lights.usda and lights/*.exr.

    Parameters
    ----------
    capture : Capture
        A static capture (every probe frame is one position; poses from the manifest).
    out_dir : path-like
    settings : FocalSettings
    command : str
        Recorded in the layers' provenance.
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` of a dask.distributed scheduler: the volume is built there
        (:func:`usdibl.distributed.distributed_focal_partial`) in slabs of ``slab_voxels``
        voxel columns along x (default :data:`SLAB_VOXELS`), each task tracing the rays of
        ``frames_per_task`` frames that the workers read from the capture's paths. The grid
        plan and the light extraction stay here. With one frame batch (the default up to
        :data:`RAYS_PER_TASK` rays) and one native thread per task (the default there), the
        volume is bit for bit the one-process volume with ``threads=1``, whatever the number
        of workers; against the multithreaded default here, counts are exact and sums agree to
        float64 rounding.
    frames_per_task, slab_voxels : int, optional

    Returns
    -------
    FocalResult
        Paths, the grid, the light extraction, timings and a one-line summary.

    Raises
    ------
    CaptureError, FrameError, VolumeError, StageError
        Bad input; OUT is left as it was.
    """
    if scheduler is not None and isinstance(scheduler, str):
        from ..distributed import scheduler_client

        with scheduler_client(scheduler) as client:  # fails fast, before any work
            return run_focal(capture, out_dir, settings, command=command, scheduler=client,
                             frames_per_task=frames_per_task, slab_voxels=slab_voxels)
    t_start = time.perf_counter()
    out = check_stage_inputs(capture, out_dir)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    samples = radiance_samples(capture, stride=settings.stride, pixel_policy=settings.pixel_policy,
                               working_space=settings.working_space)
    timings["samples"] = time.perf_counter() - t
    if len(samples) == 0:
        raise VolumeError(f"{capture.path}: the capture gives no radiance samples")
    t = time.perf_counter()
    plan = plan_grid(samples, panorama_width(capture), settings)
    timings["plan"] = time.perf_counter() - t
    t = time.perf_counter()
    if scheduler is None:
        volume = build_focal_volume(samples.origins, samples.dirs, samples.radiance, plan.grid,
                                    threads=settings.threads)
    else:
        from ..distributed import distributed_focal_partial

        n_frames = max(1, len(capture.probe.frames))
        if frames_per_task is None:  # one batch unless a task's samples would grow too large
            frames_per_task = min(n_frames, max(1, RAYS_PER_TASK * n_frames // max(len(samples), 1)))
        elif int(frames_per_task) < 1:
            raise VolumeError(f"frames per task must be >= 1, got {frames_per_task!r}")
        slab = int(slab_voxels) if slab_voxels is not None else SLAB_VOXELS
        partial = distributed_focal_partial(capture, plan.grid, scheduler=scheduler, frames_per_task=frames_per_task,
                                            slab_voxels=slab, threads=settings.threads or 1,
                                            stride=settings.stride, pixel_policy=settings.pixel_policy,
                                            working_space=settings.working_space)
        if partial.stats["rays"] != len(samples):
            raise VolumeError(f"{capture.path}: the workers traced {partial.stats['rays']} rays, this process reads "
                              f"{len(samples)}: do they see the same frames (shared storage)?")
        volume = partial.volume()
        plan = GridPlan(plan.grid, {**plan.decisions, "volume_built": (
            f"on Dask: {partial.stats['slabs']} slab(s) of {slab} voxel columns x "
            f"{math.ceil(n_frames / frames_per_task)} batch(es) of {frames_per_task} frame(s), "
            f"{settings.threads or 1} native thread(s) per task")})
    timings["volume"] = time.perf_counter() - t
    t = time.perf_counter()
    extraction = extract_lights(volume, samples, settings.lights)
    timings["lights"] = time.perf_counter() - t

    _clean_stale(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    t = time.perf_counter()
    try:
        inputs = {"manifest": f"{capture.path.name} {file_digest(capture.path)}", "frames": _frames_digest(capture)}
        params = settings.as_dict()
        decisions = dict(plan.decisions)
        decisions["threshold"] = extraction.threshold
        decisions["skipped"] = [f"{tuple(round(c, 4) for c in s.seed)}: {s.reason}" for s in extraction.skipped]
        prov = Provenance(command=command, parameters=params, inputs=inputs, decisions=decisions)
        write_focal_volume_vdb(volume, staging / VOLUME_VDB,
                               parameters={"stride": settings.stride, "capture": capture.name,
                                           **{k: v for k, v in plan.decisions.items()
                                              if k in ("bounds_from", "voxel_from")}})
        _write_volume_layer(staging / VOLUME_LAYER, volume, settings.stride, prov, capture)
        tex_dir = staging / LIGHTS_DIR
        tex_dir.mkdir()
        specs, textures, scales = [], [], []
        for i, light in enumerate(extraction.lights, start=1):
            tex = None
            if light.shape == "rect":
                name = f"{light_prim_name(i)}.exr"
                pixels, scale = light_texture_encoding(light.texture, settings.light_encoding)
                # no DateTime header (write_exr's default adds one): a rerun writes the same bytes
                write_exr(tex_dir / name, pixels, attributes={"DateTime": ""})
                tex = f"./{LIGHTS_DIR}/{name}"
                textures.append(out / LIGHTS_DIR / name)
            else:
                scale = None
            scales.append(scale)
            specs.append(replace(_light_spec(light, tex), texture_scale=scale))
        write_lights_layer(staging / LIGHTS_LAYER, specs, prov, up_axis=capture.up_axis,
                           meters_per_unit=capture.meters_per_unit, color_space=settings.working_space)
        _install(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    timings["write"] = time.perf_counter() - t
    wall = time.perf_counter() - t_start
    g = plan.grid
    desc = "; ".join(f"{light_prim_name(i)} {x.describe()}" for i, x in enumerate(extraction.lights, start=1))
    summary = (f"wrote {out} ({len(extraction.lights)} light(s){': ' + desc if desc else ''}; "
               f"{len(samples)} samples, {len(volume)} voxels of {g.voxel_size:.4g} m in a "
               f"{g.dims[0]}x{g.dims[1]}x{g.dims[2]} grid; {wall:.2f} s)")
    log.info("focal: %s", summary)
    return FocalResult(out, out / VOLUME_VDB, out / VOLUME_LAYER, out / LIGHTS_LAYER, tuple(textures), g,
                       extraction, len(samples), len(volume), timings, wall, summary,
                       str(plan.decisions.get("volume_built", "in this process")), tuple(scales))
