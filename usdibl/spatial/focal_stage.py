"""Run the focal stage: capture -> radiance samples -> focal volume -> lights -> USD layers.

:func:`compute_focal` computes (samples, grid plan, volume, lights: no file is written) and
returns a :class:`FocalComputation`; :func:`write_focal_outputs` writes one into a folder;
``run_focal(capture, OUT)`` composes them, staged, and writes

- ``OUT/volume.vdb``: the focal volume (grids radiance, count, variance, log_luminance_variance);
- ``OUT/volume.usda``: a UsdVol Volume ``/World/FocalVolume`` whose fields read that file
  (:func:`usdibl.usd.vol.define_focal_volume`);
- ``OUT/lights.usda``: the extracted lights under ``/World/Lighting/Extracted/Light_<n>``
  (:func:`usdibl.usd.lights_layer.write_lights_layer`);
- ``OUT/lights/Light_<n>.exr``: each RectLight's float32 radiance texture.

Outputs go to a staging folder beside OUT (:func:`usdibl.io.staging.staged_output`) and are
moved into place only when all of them exist and both layers pass UsdValidation, so a failure
leaves OUT as it was; staging folders of dead runs are removed by the next run. A rerun on the same inputs writes
the same bytes (no timings or temporary names in any file).

Grid planning
-------------
- bounds: given, or where the rays reach (:func:`bounds_from_rays` with ``max_distance``: every
  probe position and every point ``max_distance`` along every ray), so the volume covers the
  room around the capture region out to that distance;
- voxel size: given, or the footprint of one panorama pixel at ``footprint_distance``
  (:func:`voxel_size_from_footprint`; width = lat-long width, or pi x ball radius in pixels for
  a mirror ball, whose centre pixel spans 2 / radius radians, divided by the stride);
- capped by memory: the kernel's exact estimate (touched bricks of one thread) plus the dense
  window the light extraction may hold (48 bytes per voxel of the grid, an upper bound); while
  it exceeds the budget (``max_bytes``, else the fixed :data:`DEFAULT_GRID_BUDGET_BYTES`, never
  the memory free at the time: the grid is a function of the capture and the settings) the
  voxel grows by the cube root of the excess.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import hashlib
import logging
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..capture.colour import WORKING_SPACE
from ..capture.frames import write_exr
from ..capture.manifest import Capture
from ..errors import CaptureError, FrameError, SettingsError, VolumeError

# the encodings live with the lights writer (LIGHT_ENCODINGS re-exported here for the settings)
from ..usd.lights_layer import (
    LIGHT_ENCODINGS,
    encode_light_texture,
    light_prim_name,
    threshold_provenance_words,
    write_lights_layer,
)
from ..usd.stage import Provenance, file_digest
from ..usd.vol import (
    FOCAL_VOLUME_PRIM,
    focal_volume_parameters,
    write_focal_volume_layer,
)
from .focal_volume import (
    FocalVolume,
    GridSpec,
    bounds_from_rays,
    build_focal_volume,
    estimate_focal_memory,
    voxel_size_from_footprint,
    write_focal_volume_vdb,
)
from .light import AreaLight
from .lights import LightExtraction, LightSettings, extract_lights
from .radiance_samples import RadianceSamples, radiance_samples

__all__ = ["FocalSettings", "FocalResult", "FocalComputation", "GridPlan", "plan_grid", "panorama_width",
           "compute_focal", "write_focal_outputs", "focal_summary", "focal_description", "run_focal", "check_stage_inputs",
           "encode_light_textures", "LIGHT_ENCODINGS",
           "VOLUME_VDB", "VOLUME_LAYER", "LIGHTS_LAYER", "LIGHTS_DIR", "VOLUME_PRIM"]

log = logging.getLogger(__name__)

VOLUME_VDB = "volume.vdb"
VOLUME_LAYER = "volume.usda"
LIGHTS_LAYER = "lights.usda"
LIGHTS_DIR = "lights"
VOLUME_PRIM = FOCAL_VOLUME_PRIM
_BYTES_PER_DENSE_VOXEL = 48   # light extraction: 7 float32 / int32 fields per voxel of its window + labels
#: Memory the grid is planned against when no ``max_bytes`` is given (bytes). A fixed number, so
#: one capture gets one grid on every machine and under any load: a budget taken from the memory
#: free at that instant (the former default, half of it) coarsened the voxels of a rerun while
#: other jobs ran, and with them the lights and the room. 4 GiB is a sixth of the 23.5 GiB
#: development machine and well under a lighting workstation's; the sample room needs 15 MiB,
#: the family's largest rooms a few hundred. The kernel still refuses, with its estimate, a
#: volume that does not fit in the memory free when it runs.
DEFAULT_GRID_BUDGET_BYTES = 4 * 2**30
#: Kernel threads the plan's memory estimate assumes (its per-thread bricks): one, so the plan
#: does not change with the machine's core count either.
PLAN_THREADS = 1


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
        Memory budget the grid is planned against (default :data:`DEFAULT_GRID_BUDGET_BYTES`,
        a fixed 4 GiB, so the grid does not depend on the load of the machine).
    pixel_policy, working_space : str
        As in :func:`radiance_samples`.
    lights : LightSettings
    light_encoding : {"normalized", "radiance"}
        RectLight textures: "normalized" (default) writes the radiance divided by its mean RGB
        and the mean in intensity x color (every consumer gets at least the mean radiance;
        :func:`usdibl.usd.lights_layer.normalized_light_texture`); "radiance" writes the
        radiance itself with intensity 1, color 1 (consumers that drop RectLight textures get
        almost nothing).
    """

    voxel_size: float | None = None
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_distance: float = 3.0
    footprint_distance: float = 2.0
    stride: int = 1
    threads: int | None = None
    max_bytes: int | None = None
    pixel_policy: str = "keep-negative"
    working_space: str = WORKING_SPACE
    lights: LightSettings = field(default_factory=LightSettings)
    light_encoding: str = "normalized"

    def __post_init__(self) -> None:
        if self.light_encoding not in LIGHT_ENCODINGS:
            raise SettingsError(f"--light-encoding: light encoding must be one of {', '.join(LIGHT_ENCODINGS)}, got "
                                f"{self.light_encoding!r}")
        if self.voxel_size is not None and not (math.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise SettingsError(f"--voxel-size: voxel size must be finite and > 0 (metres), got {self.voxel_size!r}")
        for name in ("max_distance", "footprint_distance"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise SettingsError(f"--{name.replace('_', '-')}: {name.replace('_', ' ')} must be finite and > 0 "
                                    f"(metres), got {v!r}")
        if int(self.stride) < 1:
            raise SettingsError(f"--stride must be >= 1, got {self.stride!r}")
        if self.threads is not None and int(self.threads) < 1:
            raise SettingsError(f"--threads must be >= 1, got {self.threads!r}")
        if self.max_bytes is not None and int(self.max_bytes) < 1:
            raise SettingsError(f"max_bytes must be >= 1, got {self.max_bytes!r}")
        if self.bounds is not None:
            self._check_bounds()

    def _check_bounds(self) -> None:
        lo, hi = (np.asarray(b, dtype=np.float64).reshape(-1) for b in self.bounds)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise SettingsError(f"--bounds must be two finite (x, y, z) corners, got {self.bounds!r}")
        if np.any(hi <= lo):
            raise SettingsError(f"--bounds must have max > min on every axis, got {lo.tolist()} .. {hi.tolist()}")
        object.__setattr__(self, "bounds", (tuple(lo.tolist()), tuple(hi.tolist())))

    def as_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "lights"}
        out["bounds"] = None if self.bounds is None else [list(self.bounds[0]), list(self.bounds[1])]
        out["lights"] = self.lights.as_dict()
        return out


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


@dataclass(frozen=True, eq=False)
class FocalComputation:
    """What the focal stage computes before anything is written (:func:`compute_focal`).

    Attributes
    ----------
    samples : RadianceSamples
        Every radiance sample of the capture (the spatial stage reuses them).
    plan : GridPlan
        The grid and why (``decisions`` also says where the volume was built).
    volume : FocalVolume
        The focal volume, in memory.
    extraction : LightExtraction
        The extracted lights.
    light_textures : tuple
        Per light: (pixels to write, the RGB scale its prim carries) for a RectLight in the
        settings' encoding (:func:`encode_light_textures`), None for disks and spheres.
    timings : mapping
        Seconds of ``samples``, ``plan``, ``volume``, ``lights``.
    """

    samples: RadianceSamples
    plan: GridPlan
    volume: FocalVolume
    extraction: LightExtraction
    light_textures: tuple
    timings: Mapping[str, float]

    @property
    def volume_built(self) -> str:
        return str(self.plan.decisions.get("volume_built", "in this process"))

    @property
    def light_texture_scales(self) -> tuple:
        """Per light: the RGB its RectLight prim carries (None: none, or not a RectLight)."""
        return tuple(None if t is None else t[1] for t in self.light_textures)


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
    budget = int(settings.max_bytes) if settings.max_bytes is not None else DEFAULT_GRID_BUDGET_BYTES
    budget_from = "given" if settings.max_bytes is not None else f"the default plan budget of {budget >> 30} GiB"
    threads = PLAN_THREADS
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


def _light_spec(light: AreaLight, texture: str | None, scale: Any) -> AreaLight:
    """An extracted light as the writer takes it: its texture file and prim scale, and the
    extraction's record (shape, radiance, residuals, flags, merged seeds, region, cone axis) in
    ``custom``."""
    custom = {"shape": light.shape, "radiance": [round(float(c), 6) for c in light.radiance],
              "residuals": {k: round(float(v), 6) for k, v in sorted(light.residuals.items())},
              "flags": list(light.flags), "merged_seeds": [list(s) for s in light.merged_seeds],
              "region_voxels": int(light.region_voxels), "cone_axis": [round(float(c), 6) for c in light.cone_axis]}
    return replace(light, texture_file=texture, texture_scale=scale, custom=custom)


def _frames_digest(capture: Capture) -> str:
    h = hashlib.blake2b(digest_size=16)
    for p in capture.probe.images:
        h.update(file_digest(p).encode())
    return f"{len(capture.probe.images)} frames blake2b:{h.hexdigest()}"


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


# ---------------------------------------------------------------------------------------------
# compute (no file is written)


def encode_light_textures(extraction: LightExtraction, encoding: str) -> tuple:
    """Per extracted light: (pixels, prim scale) of its RectLight texture, None for other shapes."""
    return tuple(encode_light_texture(x.texture, encoding) if x.shape == "rect" else None
                 for x in extraction.lights)


def _volume_on_dask(capture: Capture, samples: RadianceSamples, plan: GridPlan, settings: FocalSettings,
                    scheduler: Any, frames_per_task: int | None,
                    slab_voxels: int | None) -> tuple[FocalVolume, GridPlan]:
    """The focal volume built on a Dask cluster in slabs (see :func:`run_focal`), and the plan
    with where it was built."""
    from .focal_tasks import distributed_focal_partial

    n_frames = max(1, len(capture.probe.frames))
    if frames_per_task is None:  # one batch unless a task's samples would grow too large
        frames_per_task = min(n_frames, max(1, RAYS_PER_TASK * n_frames // max(len(samples), 1)))
    elif int(frames_per_task) < 1:
        raise SettingsError(f"--frames-per-task must be >= 1, got {frames_per_task!r}")
    slab = int(slab_voxels) if slab_voxels is not None else SLAB_VOXELS
    partial = distributed_focal_partial(capture, plan.grid, scheduler=scheduler, frames_per_task=frames_per_task,
                                        slab_voxels=slab, threads=settings.threads or 1,
                                        stride=settings.stride, pixel_policy=settings.pixel_policy,
                                        working_space=settings.working_space)
    if partial.stats["rays"] != len(samples):
        raise VolumeError(f"{capture.path}: the workers traced {partial.stats['rays']} rays, this process reads "
                          f"{len(samples)}: do they see the same frames (shared storage)?")
    plan = GridPlan(plan.grid, {**plan.decisions, "volume_built": (
        f"on Dask: {partial.stats['slabs']} slab(s) of {slab} voxel columns x "
        f"{math.ceil(n_frames / frames_per_task)} batch(es) of {frames_per_task} frame(s), "
        f"{settings.threads or 1} native thread(s) per task")})
    return partial.volume(), plan


#: The focal stage's phases in the order its ``progress`` callback counts them (one unit each).
FOCAL_PHASES = ("samples", "grid plan", "focal volume", "lights", "write")


def compute_focal(capture: Capture, settings: FocalSettings = FocalSettings(), *,
                  samples: RadianceSamples | None = None, scheduler: Any = None, frames_per_task: int | None = None,
                  slab_voxels: int | None = None, progress: Any = None) -> FocalComputation:
    """The focal stage's computation: samples, grid plan, focal volume, lights; writes nothing.

    Parameters
    ----------
    capture : Capture
    settings : FocalSettings
    samples : RadianceSamples, optional
        The capture's radiance samples at ``settings``' stride, pixel policy and working space,
        when the caller has them (the spatial stage); built here otherwise.
    scheduler : distributed.Client, optional
        Build the volume on a Dask cluster (see :func:`run_focal`).
    frames_per_task, slab_voxels : int, optional
    progress : callable, optional
        ``progress(1)`` after each of the first four :data:`FOCAL_PHASES` (:mod:`usdibl.progress`).

    Returns
    -------
    FocalComputation

    Raises
    ------
    FrameError, VolumeError, SettingsError
        Unreadable frames, no sample, no grid within the memory budget, bad task sizes.
    """
    timings: dict[str, float] = {}
    t = time.perf_counter()
    if samples is None:
        samples = radiance_samples(capture, stride=settings.stride, pixel_policy=settings.pixel_policy,
                                   working_space=settings.working_space)
    timings["samples"] = time.perf_counter() - t
    step = progress if progress is not None else (lambda n=1: None)
    step(1)
    if len(samples) == 0:
        raise VolumeError(f"{capture.path}: the capture gives no radiance samples")
    t = time.perf_counter()
    plan = plan_grid(samples, panorama_width(capture), settings)
    timings["plan"] = time.perf_counter() - t
    step(1)
    t = time.perf_counter()
    if scheduler is None:
        volume = build_focal_volume(samples.origins, samples.dirs, samples.radiance, plan.grid,
                                    threads=settings.threads)
    else:
        volume, plan = _volume_on_dask(capture, samples, plan, settings, scheduler, frames_per_task, slab_voxels)
    timings["volume"] = time.perf_counter() - t
    step(1)
    t = time.perf_counter()
    extraction = extract_lights(volume, samples, settings.lights)
    textures = encode_light_textures(extraction, settings.light_encoding)
    timings["lights"] = time.perf_counter() - t
    step(1)
    return FocalComputation(samples, plan, volume, extraction, textures, timings)


# ---------------------------------------------------------------------------------------------
# write


def write_focal_outputs(folder: Path, focal: FocalComputation, capture: Capture, settings: FocalSettings, *,
                        command: str) -> tuple[str, ...]:
    """Write a computation's volume.vdb, volume.usda, lights/ and lights.usda into ``folder``.

    ``folder`` is a staging folder (nothing else is in ``lights/``); returns the RectLight
    texture names written there, in light order.

    Raises
    ------
    StageError, VolumeError
        A layer fails validation, or a file cannot be written.
    """
    inputs = {"manifest": f"{capture.path.name} {file_digest(capture.path)}", "frames": _frames_digest(capture)}
    decisions = dict(focal.plan.decisions)
    decisions["threshold"] = focal.extraction.threshold
    decisions["skipped"] = [f"{tuple(round(c, 4) for c in s.seed)}: {s.reason}" for s in focal.extraction.skipped]
    prov = Provenance(command=command, parameters=settings.as_dict(), inputs=inputs, decisions=decisions)
    write_focal_volume_vdb(focal.volume, folder / VOLUME_VDB,
                           parameters={"stride": settings.stride, "capture": capture.name,
                                       **{k: v for k, v in focal.plan.decisions.items()
                                          if k in ("bounds_from", "voxel_from")}})
    write_focal_volume_layer(folder / VOLUME_LAYER, f"./{VOLUME_VDB}",
                             focal_volume_parameters(focal.volume, ray_stride=settings.stride), prov,
                             up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)
    tex_dir = folder / LIGHTS_DIR
    tex_dir.mkdir()
    specs, names = [], []
    for i, (light, encoded) in enumerate(zip(focal.extraction.lights, focal.light_textures), start=1):
        tex, scale = None, None
        if encoded is not None:
            name = f"{light_prim_name(i)}.exr"
            pixels, scale = encoded
            # no DateTime header (write_exr's default adds one): a rerun writes the same bytes
            write_exr(tex_dir / name, pixels, attributes={"DateTime": ""})
            tex = f"./{LIGHTS_DIR}/{name}"
            names.append(name)
        specs.append(_light_spec(light, tex, scale))
    write_lights_layer(folder / LIGHTS_LAYER, specs, prov, up_axis=capture.up_axis,
                       meters_per_unit=capture.meters_per_unit, color_space=settings.working_space,
                       threshold_provenance=threshold_provenance_words(focal.extraction.threshold_choice))
    from ..preview import PREVIEW_NAME, write_focal_preview  # OUT/preview.png: the lights and the volume slice

    write_focal_preview(folder / PREVIEW_NAME, [t[0] for t in focal.light_textures if t is not None], focal.volume,
                        capture.up_axis, settings.working_space)
    return tuple(names)


def focal_description(focal: FocalComputation) -> str:
    """What the focal computation found, in words: the same for the same inputs and settings (no
    paths, no timings), so a layer that records it stays byte-identical on a rerun."""
    g = focal.plan.grid
    lights = focal.extraction.lights
    desc = "; ".join(f"{light_prim_name(i)} {x.describe()}" for i, x in enumerate(lights, start=1))
    return (f"{len(lights)} light(s){': ' + desc if desc else ''}; "
            f"{len(focal.samples)} samples, {len(focal.volume)} voxels of {g.voxel_size:.4g} m in a "
            f"{g.dims[0]}x{g.dims[1]}x{g.dims[2]} grid")


def focal_summary(out: Path, focal: FocalComputation, wall: float) -> str:
    """The one line the focal stage reports to the user (with its output and time; never written
    into a layer: layers record :func:`focal_description`)."""
    return f"wrote {out} ({focal_description(focal)}; {wall:.2f} s)"


def run_focal(capture: Capture, out_dir: str | os.PathLike, settings: FocalSettings = FocalSettings(), *,
              command: str = "usdibl focal", scheduler: Any = None,
              frames_per_task: int | None = None, slab_voxels: int | None = None, progress: Any = None) -> FocalResult:
    """Run the focal stage and write OUT/volume.vdb, volume.usda, lights.usda and lights/*.exr.

    :func:`compute_focal`, then :func:`write_focal_outputs` into a staging folder beside OUT,
    moved into place when every output exists.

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
    progress : callable, optional
        ``progress(1)`` after each of :data:`FOCAL_PHASES` (:mod:`usdibl.progress`).

    Returns
    -------
    FocalResult
        Paths, the grid, the light extraction, timings and a one-line summary.

    Raises
    ------
    CaptureError, FrameError, VolumeError, StageError, SettingsError
        Bad input; OUT is left as it was.
    """
    if scheduler is not None and isinstance(scheduler, str):
        from ..executor import scheduler_client

        with scheduler_client(scheduler) as client:  # fails fast, before any work
            return run_focal(capture, out_dir, settings, command=command, scheduler=client,
                             frames_per_task=frames_per_task, slab_voxels=slab_voxels, progress=progress)
    from ..io.staging import staged_output

    t_start = time.perf_counter()
    out = check_stage_inputs(capture, out_dir)
    with staged_output(out, stage="focal", root=LIGHTS_LAYER,
                       claims=(VOLUME_VDB, VOLUME_LAYER, LIGHTS_DIR, "preview.png"),
                       inputs=[capture.path.parent, *capture.probe.images]) as st:
        focal = compute_focal(capture, settings, scheduler=scheduler, frames_per_task=frames_per_task,
                              slab_voxels=slab_voxels, progress=progress)
        timings = dict(focal.timings)
        t = time.perf_counter()
        names = write_focal_outputs(st.path, focal, capture, settings, command=command)
        st.install()
    if progress is not None:
        progress(1)
    timings["write"] = time.perf_counter() - t
    wall = time.perf_counter() - t_start
    summary = focal_summary(out, focal, wall)
    log.info("focal: %s", summary)
    return FocalResult(out, out / VOLUME_VDB, out / VOLUME_LAYER, out / LIGHTS_LAYER,
                       tuple(out / LIGHTS_DIR / n for n in names), focal.plan.grid, focal.extraction,
                       len(focal.samples), len(focal.volume), timings, wall, summary, focal.volume_built,
                       focal.light_texture_scales)
