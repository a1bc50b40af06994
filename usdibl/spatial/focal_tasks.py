"""The focal volume as a reduction of tasks: in this process, or on a Dask cluster.

Each task turns a few frames into radiance samples and a partial volume (raw float64 sums,
sparse) of one slab; partials are merged in a fixed tree
(:func:`usdibl.spatial.focal_volume.merge_focal_partials`) and slabs concatenated, so the
result equals the single-process volume (counts exactly, sums to float64 rounding) whatever
the cluster. What crosses the wire: the capture (paths and poses), the grid, the frame indices
and the slab; workers read the frames themselves, so the capture must be on storage every
worker sees at the same paths.
"""
from __future__ import annotations

import json
import logging
import os
from typing import Any, Iterator, Mapping, Sequence

from ..capture.manifest import Capture
from ..errors import SettingsError
from ..executor import SchedulerError, make_executor, threads_here

__all__ = ["distributed_focal_partial", "distributed_focal_volume"]

log = logging.getLogger(__name__)


def _focal_task(capture: Capture, frames: list[int], grid, sample_kwargs: Mapping[str, Any], threads: int | None,
                log_floor: float, threads_by_host: Mapping[str, int] | None = None,
                x_range: tuple[int, int] | None = None):
    """Radiance samples of a few frames -> a partial volume of one slab (on a worker)."""
    from .focal_volume import build_focal_partial
    from .radiance_samples import radiance_samples

    if threads is None and threads_by_host is not None:  # on a worker: share the host's cores
        threads = threads_here(threads_by_host)
    key = (str(capture.path), tuple(capture.probe.images[i] for i in frames),
           tuple(_mtime_ns(capture.probe.images[i]) for i in frames), json.dumps(dict(sample_kwargs), sort_keys=True))
    s = _SAMPLES_CACHE.get(key)
    if s is None:
        # every slab of a batch needs the same samples: a worker reads its frames once, not once
        # per slab (one batch kept, so a worker's memory holds at most one batch of samples)
        _SAMPLES_CACHE.clear()
        s = radiance_samples(capture, frames=frames, **sample_kwargs)
        _SAMPLES_CACHE[key] = s
    return build_focal_partial(s.origins, s.dirs, s.radiance, grid, threads=threads, log_floor=log_floor,
                               x_range=x_range)


#: The last batch of radiance samples a focal task read, per process (see :func:`_focal_task`).
_SAMPLES_CACHE: dict = {}


def _mtime_ns(path) -> int:
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return -1


def _clear_samples_cache() -> None:
    _SAMPLES_CACHE.clear()


def _merge_task(parts: list):
    from .focal_volume import merge_focal_partials

    return merge_focal_partials(parts)


def _concat_task(parts: list):
    from .focal_volume import concatenate_focal_slabs

    return concatenate_focal_slabs(parts)


def _groups(items: Sequence, size: int) -> Iterator[list]:
    for i in range(0, len(items), size):
        yield list(items[i:i + size])


def distributed_focal_partial(capture: Capture, grid, *, scheduler: Any = None, frames: Sequence[int] | None = None,
                              frames_per_task: int | None = 1, slab_voxels: int | None = None, split_every: int = 8,
                              threads: int | None = 1, log_floor: float = 1e-8, **sample_kwargs: Any):
    """The focal volume's raw sums over a capture's probe frames, built as tasks.

    The work is cut two ways, both fixed by the arguments (never by the cluster), so the result
    does not depend on how many workers run it or which ran what:

    * in space: slabs of ``slab_voxels`` voxel columns along x (:func:`~usdibl.spatial.
      focal_volume.slab_ranges`). Each slab's task traces every ray of its frames through the
      whole grid but keeps only its slab, so a slab's memory is its own voxels and slabs join
      by concatenation: with one frame batch, the sums are bit for bit those of one process
      with the same native threads (``threads=1``: of ``build_focal_partial(..., threads=1)``);
    * in rays: batches of ``frames_per_task`` frames; a slab's batches merge in a fixed tree
      (``split_every`` per merge task; Chan's update for the luminance M2): counts exact, sums
      to float64 rounding.

    Parameters
    ----------
    capture : Capture
    grid : GridSpec
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` (or a client); None: in this process, task by task.
    frames : sequence of int, optional
        Positions in ``capture.probe.frames``; default all.
    frames_per_task : int, optional
        Frames whose radiance samples one task traces; None: all in one batch.
    slab_voxels : int, optional
        Slab width in voxels (rounded up to 8-voxel bricks); None: the whole grid, one slab.
    split_every : int
        Partials merged per reduction task.
    threads : int, optional
        Native threads per task; None: the worker host's cores shared among its Dask threads
        (all cores without a scheduler). Fixed ``threads`` keep results independent of the
        cluster.
    log_floor : float
    **sample_kwargs
        Passed to :func:`usdibl.spatial.radiance_samples.radiance_samples` (``stride``,
        ``min_luminance_percentile``, ``pixel_policy``, ...).

    Returns
    -------
    usdibl.spatial.focal_volume.FocalPartial
        ``.volume()`` is the FocalVolume. ``stats``: ``partials`` (frame batches), ``slabs``.

    Notes
    -----
    What crosses the wire: the capture (paths and poses), the grid, the frame indices and the
    slab; workers read the frames themselves. Results coming back are the slabs' sparse sums.
    A ray partition makes every batch a whole-grid partial when the panoramas see the whole
    room (each 256 x 128 panorama of the sample room touches 60 % of its grid), so slabs are
    the cut that scales with the grid, batches the one that scales with the number of frames.
    """
    from .focal_volume import slab_ranges

    if (frames_per_task is not None and frames_per_task < 1) or split_every < 2:
        raise SettingsError(f"frames_per_task must be >= 1 and split_every >= 2, got {frames_per_task}, {split_every}")
    indices = list(range(len(capture.probe.frames))) if frames is None else [int(i) for i in frames]
    if not indices:
        raise SettingsError("distributed_focal_partial: no frames")
    batches = list(_groups(indices, frames_per_task or len(indices)))
    slabs = [None] if slab_voxels is None else slab_ranges(grid, slab_voxels)
    kw = dict(sample_kwargs)
    if scheduler is None:
        return _partial_here(capture, grid, batches, slabs, kw, threads, log_floor, split_every, slab_voxels is None)
    return _partial_on_dask(capture, grid, scheduler, batches, slabs, kw, threads, log_floor, split_every,
                            slab_voxels is None)


def _partial_here(capture: Capture, grid, batches: list, slabs: list, kw: Mapping[str, Any], threads: int | None,
                  log_floor: float, split_every: int, one_slab: bool):
    """The tasks of :func:`distributed_focal_partial` in this process, in the same tree."""
    done = []
    try:
        for xr in slabs:
            parts = [_focal_task(capture, b, grid, kw, threads, log_floor, None, xr) for b in batches]
            while len(parts) > 1:
                parts = [_merge_task(g) for g in _groups(parts, split_every)]
            done.append(parts[0])
    finally:
        _clear_samples_cache()
    return done[0] if one_slab else _concat_task(done)


def _partial_on_dask(capture: Capture, grid, scheduler: Any, batches: list, slabs: list, kw: Mapping[str, Any],
                     threads: int | None, log_floor: float, split_every: int, one_slab: bool):
    """The tasks of :func:`distributed_focal_partial` on a Dask cluster; slabs gathered here."""
    runner = make_executor(scheduler, 1)
    try:
        client = runner.client
        heads = []
        for si, xr in enumerate(slabs):
            # the capture travels with each task (paths and poses: small); scattering it would tie
            # the tasks to the workers holding the copy, and a worker's death would lose it
            level = [runner.submit(_focal_task, capture, b, grid, kw, threads, log_floor, runner.threads_by_host, xr,
                                   key=f"usdibl-focal-s{si:03d}-{i:05d}")
                     for i, b in enumerate(batches)]
            depth = 0
            while len(level) > 1:
                depth += 1
                level = [runner.submit(_merge_task, g, key=f"usdibl-focal-s{si:03d}-merge{depth}-{i:05d}")
                         for i, g in enumerate(_groups(level, split_every))]
            heads.append(level[0])
        from distributed import KilledWorker

        try:
            if one_slab:
                return heads[0].result()
            # gathered here and joined in this process: each slab comes back once
            return _concat_task(client.gather(heads))
        except KilledWorker as exc:
            raise SchedulerError(f"a focal-volume task kept killing its workers; giving up ({exc})") from None
        finally:
            try:  # the workers' cached samples are not needed once the slabs are back
                client.run(_clear_samples_cache)
            except Exception:  # noqa: BLE001 - best effort: a worker may be gone
                log.debug("could not clear the workers' sample caches", exc_info=True)
    finally:
        runner.close()


def distributed_focal_volume(capture: Capture, grid, **kwargs: Any):
    """:func:`distributed_focal_partial` turned into a :class:`~usdibl.spatial.focal_volume.FocalVolume`."""
    return distributed_focal_partial(capture, grid, **kwargs).volume()
