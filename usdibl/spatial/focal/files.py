"""The focal volume's files: a :class:`~.kernel.FocalVolume` to and from OpenVDB.

The file layout and the file access are :mod:`usdibl.io.vdb`'s (the one room for VDB files);
here the arrays it reads become a validated grid and a focal volume.
"""
from __future__ import annotations

import os

from ...io.vdb import FOCAL_VDB_GRIDS, read_focal_vdb, write_focal_volume_vdb
from .grid import GridSpec
from .kernel import FocalVolume

__all__ = ["FOCAL_VDB_GRIDS", "read_focal_volume_vdb", "write_focal_volume_vdb"]


def read_focal_volume_vdb(path: str | os.PathLike) -> FocalVolume:
    """Read a focal volume written by :func:`write_focal_volume_vdb`.

    Raises
    ------
    VolumeError
        Unreadable file, a missing grid, grids whose voxels disagree, or a stored grid that is
        not a valid :class:`GridSpec`.
    """
    c = read_focal_vdb(path)
    grid = GridSpec(c.bounds_min, c.voxel_size, c.dims)
    return FocalVolume(grid, c.ijk, c.count, c.mean, c.luminance_variance, c.log_luminance_variance, dict(c.stats))
