"""Public rendering API: :func:`render`, :func:`irradiance_at`,
:func:`radiance_along`, :func:`write_exr`.

All three share :func:`usdibl_hydra.scene.load_scene` (one load per stage
file, time code and modification time).  Work is split into tiles (render)
or blocks (probes); each is seeded with ``numpy.random.default_rng([seed,
index])`` so the result does not depend on the number of workers or their
scheduling.  Tiles run on a thread pool by default: Embree releases the GIL
inside ``rtcIntersect1/rtcOccluded1`` loops and the numpy kernels release it
on large arrays; ``executor="process"`` uses spawned processes instead (each
reloads the scene), see ``bench.py`` for the measured comparison.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time as _time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import RenderError
from .files import default_file_mode
from .integrator import trace_paths
from .scene import load_scene

__all__ = ["RenderResult", "render", "irradiance_at", "radiance_along", "write_exr",
           "TILE_SIZE"]

_LOG = logging.getLogger(__name__)

TILE_SIZE = 16
_MAX_RAYS_PER_PASS = 1 << 16


@dataclass
class RenderResult:
    """Output of :func:`render`.

    Attributes
    ----------
    image : (H, W, 3) float32
        Linear radiance, unclipped.
    skipped : list[str]
        ``"<prim path>: <why>"`` for prims that could not be rendered.
    camera : str
        The camera prim used.
    time : float | None
        The time code rendered (``None`` = default time).
    stats : dict
        ``seconds``, ``paths`` and ``paths_per_second``.
    """

    image: np.ndarray
    skipped: list[str] = field(default_factory=list)
    camera: str = ""
    time: float | None = None
    stats: dict = field(default_factory=dict)


def _tiles(width: int, height: int, size: int | None = None) -> list[tuple[int, int, int, int]]:
    size = TILE_SIZE if size is None else size
    return [(x0, y0, min(x0 + size, width), min(y0 + size, height))
            for y0 in range(0, height, size) for x0 in range(0, width, size)]


def _render_tile(scene, cam, tile, tile_index: int, width: int, height: int, spp: int,
                 seed: int, max_depth: int) -> np.ndarray:
    x0, y0, x1, y1 = tile
    rng = np.random.default_rng([int(seed), int(tile_index)])
    tw, th = x1 - x0, y1 - y0
    npix = tw * th
    yy, xx = np.meshgrid(np.arange(y0, y1), np.arange(x0, x1), indexing="ij")
    xx = xx.ravel().astype(np.float64)
    yy = yy.ravel().astype(np.float64)
    acc = np.zeros((npix, 3))
    per_pass = max(1, min(spp, _MAX_RAYS_PER_PASS // max(npix, 1)))
    done = 0
    while done < spp:
        k = min(per_pass, spp - done)
        jit = rng.random((npix * k, 2))
        px = np.repeat(xx, k) + jit[:, 0]
        py = np.repeat(yy, k) + jit[:, 1]
        o, d = cam.rays(px, py, width, height)
        lrad = trace_paths(scene, o, d, rng, max_depth)
        acc += lrad.reshape(npix, k, 3).sum(axis=1)
        done += k
    return (acc / spp).reshape(th, tw, 3)


def _process_worker(stage_path: str, time: float | None, camera: str | None,
                    tiles: list[tuple[int, tuple]], width: int, height: int, spp: int, seed: int,
                    max_depth: int) -> list[tuple[int, np.ndarray]]:
    scene = load_scene(stage_path, time)
    cam = scene.camera(camera)
    return [(i, _render_tile(scene, cam, t, i, width, height, spp, seed, max_depth))
            for i, t in tiles]


def _check_common(spp: int, res: tuple[int, int] | None = None) -> None:
    if int(spp) < 1:
        raise RenderError(f"spp must be >= 1, got {spp}")
    if res is not None:
        if len(res) != 2 or int(res[0]) < 1 or int(res[1]) < 1:
            raise RenderError(f"resolution must be two positive integers (W, H), got {res}")


def render(stage_path: str | os.PathLike, *, camera: str | None = None,
           time: float | None = None, spp: int = 16, res: tuple[int, int] = (320, 240),
           seed: int = 0, max_depth: int = 5, threads: int | None = None, prt: bool = False,
           executor: str = "thread", progress: Callable[[int, int], None] | None = None,
           prt_order: int | None = None, prt_dirs: int = 128) -> RenderResult:
    """Render a USD stage through one of its cameras.

    Parameters
    ----------
    stage_path : path-like
        Any USD file (usda/usdc/usdz).
    camera : str, optional
        Camera prim path; default the first UsdGeomCamera in traversal order.
    time : float, optional
        Time code; default the stage's start time code (or the default time
        when the stage authors no range).
    spp : int
        Paths per pixel (jittered box filter).
    res : (W, H)
        Image size.
    seed : int
        Seed; the image is bit-identical for equal seeds, whatever ``threads``.
    max_depth : int
        Maximum bounces (pbrt-v4 semantics, 1 = direct lighting only).
    threads : int, optional
        Worker count (default ``os.cpu_count()``).
    prt : bool
        Real-time path: PRT-shaded meshes (dome lighting only, see
        :mod:`usdibl_hydra.prt`) rather than path tracing.
    executor : {"thread", "process"}
        Tile parallelism backend.
    progress : callable(done, total), optional
        Called after each finished tile.
    prt_order, prt_dirs : int
        PRT SH order (default: the dome's ``usdibl:sh:order`` or 3) and
        transfer directions per vertex.

    Returns
    -------
    RenderResult

    Raises
    ------
    RenderError
        Missing stage / camera, or bad arguments.
    """
    _check_common(spp, res)
    width, height = int(res[0]), int(res[1])
    stage_path = os.fspath(stage_path)
    t0 = _time.perf_counter()
    scene = load_scene(stage_path, time)
    cam = scene.camera(camera)
    time_value = None if scene.time.IsDefault() else float(scene.time.GetValue())
    if prt:
        from .prt import render_prt

        image = render_prt(scene, cam, width, height, spp=spp, seed=seed, order=prt_order,
                           n_dirs=prt_dirs)
    else:
        job = _TileJob(stage_path, time, width, height, spp, seed, max_depth)
        image = _render_tiles(scene, cam, job, threads, executor, progress)
    dt = _time.perf_counter() - t0
    paths = width * height * spp
    return RenderResult(image=image.astype(np.float32), skipped=list(scene.skipped),
                        camera=cam.path, time=time_value,
                        stats={"seconds": dt, "paths": paths,
                               "paths_per_second": paths / max(dt, 1e-9)})


@dataclass(frozen=True)
class _TileJob:
    """What every tile of one :func:`render` call shares."""

    stage_path: str
    time: float | None
    width: int
    height: int
    spp: int
    seed: int
    max_depth: int


def _render_tiles(scene, cam, job: _TileJob, threads: int | None, executor: str,
                  progress: Callable[[int, int], None] | None) -> np.ndarray:
    """Path trace all tiles of the image on the chosen backend; ``(H, W, 3)`` float64.

    Tile ``i`` is seeded with ``(seed, i)`` whichever worker renders it, so the backends and
    worker counts give bit-identical images.
    """
    tiles = _tiles(job.width, job.height)
    image = np.zeros((job.height, job.width, 3))
    workers = int(threads) if threads else (os.cpu_count() or 1)
    workers = max(1, min(workers, len(tiles)))
    done = 0

    def place(i: int, block: np.ndarray) -> None:
        nonlocal done
        x0, y0, x1, y1 = tiles[i]
        image[y0:y1, x0:x1] = block
        done += 1
        if progress is not None:
            progress(done, len(tiles))

    def one(i: int) -> np.ndarray:
        return _render_tile(scene, cam, tiles[i], i, job.width, job.height, job.spp, job.seed,
                            job.max_depth)

    if executor == "process" and workers > 1:
        _tiles_on_processes(job, cam.path, tiles, workers, place)
    elif executor not in ("thread", "process"):
        raise RenderError(f"executor must be 'thread' or 'process', got {executor!r}")
    elif workers == 1:
        for i in range(len(tiles)):
            place(i, one(i))
    else:
        with ThreadPoolExecutor(workers) as pool:
            futs = {pool.submit(one, i): i for i in range(len(tiles))}
            for fut in as_completed(futs):
                place(futs[fut], fut.result())
    return image


def _tiles_on_processes(job: _TileJob, camera: str, tiles: list[tuple[int, int, int, int]],
                        workers: int, place: Callable[[int, np.ndarray], None]) -> None:
    """Render the tiles on ``workers`` spawned processes (tile ``i`` on worker ``i % workers``);
    each process reloads the scene."""
    import multiprocessing as mp

    chunks = [[(i, tiles[i]) for i in range(w, len(tiles), workers)] for w in range(workers)]
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        futs = [pool.submit(_process_worker, job.stage_path, job.time, camera, c, job.width,
                            job.height, job.spp, job.seed, job.max_depth) for c in chunks]
        for fut in futs:
            for i, block in fut.result():
                place(i, block)


_BLOCK = 2048


def _probe(stage_path, origins, second, time, spp, seed, max_depth, threads, mode: str
           ) -> np.ndarray:
    _check_common(spp)
    scene = load_scene(os.fspath(stage_path), time)
    a = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(second, dtype=np.float64).reshape(-1, 3)
    if a.shape != b.shape:
        raise RenderError(f"points/origins {a.shape} and normals/dirs {b.shape} differ in shape")
    n = a.shape[0]
    out = np.zeros((n, 3))
    blocks = [(i, s, min(s + _BLOCK, n)) for i, s in enumerate(range(0, n, _BLOCK))]

    def run(block) -> tuple[int, int, np.ndarray]:
        i, s, e = block
        rng = np.random.default_rng([int(seed), int(i)])
        k = e - s
        acc = np.zeros((k, 3))
        per = max(1, min(spp, _MAX_RAYS_PER_PASS // max(k, 1)))
        done = 0
        while done < spp:
            c = min(per, spp - done)
            aa = np.repeat(a[s:e], c, axis=0)
            bb = np.repeat(b[s:e], c, axis=0)
            if mode == "irradiance":
                lr = trace_paths(scene, None, None, rng, max_depth, start_points=aa,
                                 start_normals=bb)
            else:
                lr = trace_paths(scene, aa, bb, rng, max_depth)
            acc += lr.reshape(k, c, 3).sum(axis=1)
            done += c
        return s, e, acc / spp

    workers = int(threads) if threads else (os.cpu_count() or 1)
    workers = max(1, min(workers, len(blocks)))
    if workers == 1:
        results = [run(b_) for b_ in blocks]
    else:
        with ThreadPoolExecutor(workers) as pool:
            results = list(pool.map(run, blocks))
    for s, e, v in results:
        out[s:e] = v
    if mode == "irradiance":
        out *= np.pi
    return out


def irradiance_at(stage_path: str | os.PathLike, points: np.ndarray, normals: np.ndarray, *,
                  time: float | None = None, spp: int = 64, seed: int = 0, max_depth: int = 5,
                  threads: int | None = None) -> np.ndarray:
    """Irradiance ``E = integral L_i cos`` over the hemisphere of each normal.

    Parameters
    ----------
    stage_path : path-like
    points, normals : (N, 3)
        World positions and (unit) normals of the receivers; the hemisphere
        is the side ``normals`` point to.
    time, spp, seed, max_depth, threads
        As :func:`render`; ``spp`` paths per point.

    Returns
    -------
    (N, 3) float64 irradiance (same units as radiance x sr).

    Notes
    -----
    Estimated as ``pi`` times the outgoing radiance of a virtual albedo-1
    Lambertian at the point, path traced with NEE + MIS (so small lights
    converge quickly); all light, direct and indirect, is included.
    """
    return _probe(stage_path, points, normals, time, spp, seed, max_depth, threads,
                  "irradiance")


def radiance_along(stage_path: str | os.PathLike, origins: np.ndarray, dirs: np.ndarray, *,
                   time: float | None = None, spp: int = 16, seed: int = 0,
                   max_depth: int = 5, threads: int | None = None) -> np.ndarray:
    """Radiance seen along rays (emission at the first hit + path-traced reflection).

    Rays that escape return the environment (dome / distant lights); lights
    crossed on the way add their emission.  Returns ``(N, 3)`` float64.
    """
    return _probe(stage_path, origins, dirs, time, spp, seed, max_depth, threads, "radiance")


def write_exr(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write ``(H, W, C)`` float data as a float32 OpenEXR, atomically.

    The file is written to a temporary name in the target directory and moved
    into place with :func:`os.replace`, so readers never see a partial file.
    """
    import OpenImageIO as oiio

    img = np.ascontiguousarray(np.asarray(image, dtype=np.float32))
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3:
        raise RenderError(f"image must be (H, W, C), got shape {img.shape}")
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise RenderError(f"output directory does not exist: {directory}")
    fd, tmp = tempfile.mkstemp(suffix=".exr", prefix=".tmp-", dir=directory)
    os.close(fd)
    try:
        h, w, c = img.shape
        spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
        if c == 3:
            spec.channelnames = ("R", "G", "B")
        elif c == 4:
            spec.channelnames = ("R", "G", "B", "A")
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise RenderError(f"cannot write EXR {path}: {oiio.geterror()}")
        ok = out.write_image(img)
        out.close()
        if not ok:
            raise RenderError(f"cannot write EXR {path}: {oiio.geterror()}")
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
