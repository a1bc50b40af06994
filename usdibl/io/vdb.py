"""OpenVDB files: sparse grids written atomically and read back, and the focal volume's layout.

The one place usdibl reads or writes ``.vdb`` files (through the native core's OpenVDB
bindings, ``usdibl._native.write_grids`` / ``read_grids``). Two layers:

- :func:`write_sparse_grids` / :func:`read_sparse_grids`: any set of float or vec3s grids
  sharing one transform, written atomically (temp name + ``os.replace``);
- :func:`write_focal_volume_vdb` / :func:`read_focal_vdb`: a focal volume's file, the grids of
  :data:`FOCAL_VDB_GRIDS` with its metadata. The reader returns plain arrays
  (:class:`FocalVdbContents`); :func:`usdibl.spatial.focal_volume.read_focal_volume_vdb` makes
  a :class:`~usdibl.spatial.focal_volume.FocalVolume` of them. This module imports nothing of
  :mod:`usdibl.spatial` (the writer takes any object with a focal volume's attributes), so the
  dependency runs one way: spatial -> io.

References
----------
Museth, K. (2013). VDB: High-resolution sparse volumes with dynamic topology. ACM TOG 32(3).
"""
from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..errors import VolumeError

if TYPE_CHECKING:  # pragma: no cover - types only: io must not import spatial at run time
    from ..spatial.focal_volume import FocalVolume

__all__ = ["FOCAL_VDB_GRIDS", "SparseGrid", "FocalVdbContents", "write_sparse_grids", "read_sparse_grids",
           "write_focal_volume_vdb", "read_focal_vdb", "DEFAULT_COMPRESSION"]

log = logging.getLogger(__name__)

#: Grids of a focal-volume .vdb: (grid name, VDB value type, meaning).
FOCAL_VDB_GRIDS = (
    ("radiance", "vec3s", "mean RGB radiance of the samples crossing the voxel, nits"),
    ("count", "float", "number of samples crossing the voxel"),
    ("variance", "float", "population variance of Rec.709 luminance, nits^2"),
    ("log_luminance_variance", "float", "population variance of ln(max(Y, log_floor))"),
)
#: Grid compression: Blosc, because OpenVDB honours only the active-mask part of ZIP for fog
#: volumes (the values would be stored uncompressed).
DEFAULT_COMPRESSION = "blosc"
#: Log floor recorded for a volume whose stats do not name one (the kernel's default, nits).
_DEFAULT_LOG_FLOOR = 1e-8
#: Permission bits of a written file before the umask (mkstemp makes 0600): an ordinary file.
_FILE_MODE = 0o666


@dataclass(frozen=True)
class SparseGrid:
    """One sparse grid: active voxel indices, their values and the grid's metadata.

    ``ijk`` (M, 3) int32; ``values`` (M,) float32 (a ``float`` grid) or (M, 3) float32 (a
    ``vec3s`` grid); ``metadata`` strings, numbers or booleans stored on the grid.
    """

    name: str
    ijk: NDArray[np.int32]
    values: NDArray[np.float32]
    metadata: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class FocalVdbContents:
    """What a focal-volume file holds, as plain arrays (voxels sorted by flat key (i, j, k)).

    ``bounds_min``, ``voxel_size`` and ``dims`` are the grid as stored (not yet validated);
    ``stats`` the build's statistics; the arrays are those of
    :class:`~usdibl.spatial.focal_volume.FocalVolume`.
    """

    bounds_min: tuple[float, ...]
    voxel_size: float
    dims: tuple[int, ...]
    stats: Mapping[str, Any]
    ijk: NDArray[np.int32]
    count: NDArray[np.uint64]
    mean: NDArray[np.float32]
    luminance_variance: NDArray[np.float32]
    log_luminance_variance: NDArray[np.float32]


def _native():
    from .. import _native

    return _native


def _apply_umask(path: str) -> None:
    """Give a mkstemp file the permissions an ordinary ``open`` would (mode 0666 less the umask)."""
    umask = os.umask(0o022)  # the umask can only be read by setting it: set any value, restore at once
    os.umask(umask)
    os.chmod(path, _FILE_MODE & ~umask)


def write_sparse_grids(path: str | os.PathLike, grids: Sequence[SparseGrid], *, voxel_size: float,
                       translation: Sequence[float], metadata: Mapping[str, Any] | None = None,
                       grid_class: str = "fog volume", compression: str = DEFAULT_COMPRESSION,
                       what: str = "the grids") -> Path:
    """Write grids sharing one transform to an OpenVDB file, atomically.

    Parameters
    ----------
    path : path-like
        Target .vdb; its folder is created. A temporary file beside it is renamed over it
        (``os.replace``) once complete, so a reader never sees a partial file.
    grids : sequence of SparseGrid
    voxel_size : float
        Uniform scale of the transform (metres per index unit).
    translation : (3,) floats
        World position of index (0, 0, 0).
    metadata : mapping, optional
        File metadata (strings, numbers, booleans).
    grid_class : str
        OpenVDB grid class of every grid (``fog volume``, ``level set``, ``unknown``).
    compression : {"blosc", "zip", "none"}
    what : str
        Named in the error message.

    Returns
    -------
    Path

    Raises
    ------
    VolumeError
        The native writer refused the grids or could not write the file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".vdb.tmp", dir=path.parent)
    os.close(fd)
    try:
        _native().write_grids(tmp, [g.name for g in grids], [g.ijk for g in grids], [g.values for g in grids],
                              [dict(g.metadata) for g in grids], float(voxel_size), tuple(translation), grid_class,
                              dict(metadata or {}), compression)
        _apply_umask(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, (ValueError, RuntimeError)):
            raise VolumeError(f"{path}: could not write {what} ({exc})") from None
        raise
    return path


def read_sparse_grids(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """File metadata and grids by name of an OpenVDB file.

    Each grid is the native reader's record: ``name``, ``type``, ``grid_class``, ``coords``
    (M, 3) int32, ``values``, ``voxel_size``, ``translation``, ``metadata``.

    Raises
    ------
    VolumeError
        No such file, or not a readable OpenVDB file.
    """
    path = Path(path)
    if not path.is_file():
        raise VolumeError(f"{path}: no such focal-volume file")
    try:
        data = _native().read_grids(str(path))
    except (RuntimeError, ValueError) as exc:
        raise VolumeError(f"{path}: {exc}") from None
    return data["metadata"], {gr["name"]: gr for gr in data["grids"]}


def _focal_file_metadata(volume: "FocalVolume", parameters: Mapping[str, Any]) -> dict[str, Any]:
    from .. import __version__

    g = volume.grid
    # no timings: a rerun on the same inputs writes the same metadata
    stats = {k: v for k, v in volume.stats.items()
             if isinstance(v, (bool, int, float, str)) and not k.startswith("seconds")}
    return {
        "units": "nits",
        "creator": f"usdibl {__version__}",
        "sample_count": int(volume.stats.get("rays_traced", 0)),
        "voxel_size": float(g.voxel_size),
        "bounds_min": json.dumps(list(g.bounds_min)),
        "bounds_max": json.dumps(list(g.bounds_max)),
        "dims": json.dumps(list(g.dims)),
        "parameters": json.dumps(dict(parameters), sort_keys=True, default=str),
        "stats": json.dumps(stats, sort_keys=True),
    }


def _focal_grids(volume: "FocalVolume") -> list[SparseGrid]:
    ijk = np.ascontiguousarray(volume.ijk, dtype=np.int32)
    floor = float(volume.stats.get("log_floor", _DEFAULT_LOG_FLOOR))
    (radiance, _, q_radiance), (count, _, q_count), (variance, _, q_var), (log_var, _, q_log) = FOCAL_VDB_GRIDS
    return [
        SparseGrid(radiance, ijk, np.ascontiguousarray(volume.mean, dtype=np.float32),
                   {"units": "nits", "quantity": q_radiance, "vector_type": "invariant"}),
        SparseGrid(count, ijk, np.ascontiguousarray(volume.count, dtype=np.float32),
                   {"units": "samples", "quantity": q_count}),
        SparseGrid(variance, ijk, np.ascontiguousarray(volume.luminance_variance, dtype=np.float32),
                   {"units": "nits^2", "quantity": q_var}),
        SparseGrid(log_var, ijk, np.ascontiguousarray(volume.log_luminance_variance, dtype=np.float32),
                   {"units": "ln(nits)^2", "quantity": q_log, "log_floor": floor}),
    ]


def write_focal_volume_vdb(
    volume: "FocalVolume",
    path: str | os.PathLike,
    *,
    parameters: Mapping[str, Any] | None = None,
    compression: str = DEFAULT_COMPRESSION,
) -> Path:
    """Write the focal volume as an OpenVDB file, atomically (temp name + os.replace).

    Grids (fog volumes, one shared transform: uniform scale voxel_size, translation
    bounds_min + voxel_size / 2, so VDB index (i, j, k) is the voxel's centre):

    - ``radiance``: vec3s mean RGB radiance, nits (vector type "invariant": a colour, not a
      direction that transforms with the grid);
    - ``count``: float samples per voxel (exact up to 2^24);
    - ``variance``: float population variance of Rec.709 luminance, nits^2 (luminance, not
      per channel: the kernel keeps luminance moments);
    - ``log_luminance_variance``: float variance of ln(max(Y, log_floor)).

    File metadata: ``units`` "nits", ``sample_count``, ``voxel_size``, ``bounds_min``,
    ``bounds_max``, ``dims`` (JSON), ``parameters`` (JSON), ``stats`` (JSON), ``creator``.

    Parameters
    ----------
    volume : FocalVolume
        Or any object with its attributes (``grid``, ``ijk``, ``count``, ``mean``,
        ``luminance_variance``, ``log_luminance_variance``, ``stats``).
    path : path-like
        Target .vdb; its folder is created.
    parameters : mapping, optional
        How the volume was made (stored as JSON in the file metadata).
    compression : {"blosc", "zip", "none"}
        Blosc by default: OpenVDB honours only the active-mask part of ZIP for fog volumes.

    Returns
    -------
    Path
    """
    g = volume.grid
    h = g.voxel_size
    translation = tuple(b + 0.5 * h for b in g.bounds_min)
    path = write_sparse_grids(path, _focal_grids(volume), voxel_size=float(h), translation=translation,
                              metadata=_focal_file_metadata(volume, dict(parameters or {})),
                              compression=compression, what="the focal volume")
    log.info("wrote %s: %d voxels, voxel size %g m", path, len(volume), h)
    return path


def _flat_keys(ijk: NDArray, dims: Sequence[int]) -> NDArray[np.int64]:
    a = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    _, ny, nz = (int(d) for d in dims)
    return (a[:, 0] * ny + a[:, 1]) * nz + a[:, 2]


def read_focal_vdb(path: str | os.PathLike) -> FocalVdbContents:
    """The arrays of a focal-volume file written by :func:`write_focal_volume_vdb`.

    Raises
    ------
    VolumeError
        Unreadable file, metadata that is not a usdibl focal volume's, a missing grid, or grids
        whose voxels disagree.
    """
    path = Path(path)
    meta, grids = read_sparse_grids(path)
    try:
        bounds_min = tuple(float(x) for x in json.loads(meta["bounds_min"]))
        voxel_size = float(meta["voxel_size"])
        dims = tuple(int(x) for x in json.loads(meta["dims"]))
        stats = dict(json.loads(meta.get("stats", "{}")))
        if len(dims) != 3:
            raise ValueError(f"dims {list(dims)} are not 3 numbers")
    except (KeyError, ValueError, TypeError) as exc:
        raise VolumeError(f"{path}: not a usdibl focal volume (metadata: {exc})") from None
    missing = [name for name, _, _ in FOCAL_VDB_GRIDS if name not in grids]
    if missing:
        raise VolumeError(f"{path}: missing grid(s) {', '.join(missing)}")
    ref = grids["count"]
    keys = _flat_keys(ref["coords"], dims)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    ijk = np.ascontiguousarray(ref["coords"][order], dtype=np.int32)

    def aligned(name: str) -> np.ndarray:
        gr = grids[name]
        k = _flat_keys(gr["coords"], dims)
        o = np.argsort(k, kind="stable")
        if k.shape != keys.shape or not np.array_equal(k[o], keys):
            raise VolumeError(f"{path}: grid {name!r} does not cover the same voxels as 'count'")
        return np.ascontiguousarray(gr["values"][o], dtype=np.float32)

    count = np.rint(aligned("count")).astype(np.uint64)
    mean = aligned("radiance")
    if mean.ndim != 2 or mean.shape[1] != 3:
        raise VolumeError(f"{path}: grid 'radiance' is not vec3s")
    return FocalVdbContents(bounds_min, voxel_size, dims, stats, ijk, count, mean, aligned("variance"),
                            aligned("log_luminance_variance"))
