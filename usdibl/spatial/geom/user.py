"""User geometry: meshes from a user's USD layer, checked and triangulated.

Meshes modelled or corrected by hand (read by :func:`usdibl.usd.geometry_layer.read_meshes`)
replace or join the automatic model; every mesh is validated first, with errors that name the
layer, the prim and the problem.
"""
from __future__ import annotations

import logging
import os
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import GeometryError
from .model import SurfaceMesh

__all__ = ["validate_mesh", "user_geometry", "MIN_TRIANGLE_AREA"]

log = logging.getLogger(__name__)

#: Triangles with a smaller area are degenerate, m^2 (a square of 10 micrometres: below any
#: modelled detail, above float64 noise of the cross product at room scale).
MIN_TRIANGLE_AREA = 1e-10


def validate_mesh(name: str, points: ArrayLike, counts: ArrayLike, indices: ArrayLike, *, where: str,
                  min_area: float = MIN_TRIANGLE_AREA) -> tuple[NDArray[np.float64], NDArray[np.int32], int]:
    """Check and fan-triangulate a polygon mesh; drop zero-area triangles.

    Parameters
    ----------
    name : str
        The prim or mesh name (for messages).
    points, counts, indices : array_like
        USD-style points (V, 3), faceVertexCounts (F,) and faceVertexIndices.
    where : str
        The file (and prim) named in errors.
    min_area : float
        Triangles with a smaller area (m^2) are degenerate: dropped, counted.

    Returns
    -------
    points (V, 3) float64, triangles (T, 3) int32, number of degenerate triangles dropped

    Raises
    ------
    GeometryError
        Non-finite points, counts that do not add up to the indices, indices out of range,
        faces with fewer than 3 vertices, or no triangle with area left (a degenerate atlas).
    """
    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(counts, dtype=np.int64).reshape(-1)
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise GeometryError(f"{where}: mesh {name!r} has no points (shape {p.shape})")
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
        raise GeometryError(f"{where}: mesh {name!r} has non-finite points (first at index {bad})")
    if len(c) == 0:
        raise GeometryError(f"{where}: mesh {name!r} has no faces")
    if np.any(c < 3):
        raise GeometryError(f"{where}: mesh {name!r} has {int(np.sum(c < 3))} face(s) with fewer than 3 vertices")
    if int(c.sum()) != len(idx):
        raise GeometryError(f"{where}: mesh {name!r}: faceVertexCounts add up to {int(c.sum())} but there are "
                            f"{len(idx)} faceVertexIndices")
    if idx.min() < 0 or idx.max() >= len(p):
        raise GeometryError(f"{where}: mesh {name!r}: faceVertexIndices out of range [0, {len(p) - 1}] "
                            f"(min {int(idx.min())}, max {int(idx.max())})")
    starts = np.concatenate([[0], np.cumsum(c)[:-1]])
    ntri = c - 2
    face = np.repeat(np.arange(len(c)), ntri)
    first = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    k = np.arange(face.size) - first[face] + 1
    tri = np.stack([idx[starts[face]], idx[starts[face] + k], idx[starts[face] + k + 1]], axis=1)
    q = p[tri]
    area = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    good = area > min_area
    dropped = int((~good).sum())
    if not good.any():
        raise GeometryError(f"{where}: mesh {name!r}: all {len(tri)} triangles have zero area "
                            "(a degenerate atlas: nothing to put a texture on)")
    if dropped:
        log.warning("%s: mesh %r: dropped %d zero-area triangle(s) of %d", where, name, dropped, len(tri))
    return p, tri[good].astype(np.int32), dropped


def user_geometry(records: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> list[SurfaceMesh]:
    """Validate meshes read from a user's USD layer into :class:`SurfaceMesh` (kind ``user``).

    Parameters
    ----------
    records : sequence of mappings
        From :func:`usdibl.usd.geometry_layer.read_meshes`: ``name``, ``prim``,
        ``points`` (world), ``counts``, ``indices``, optional ``kind``.
    path : path-like
        The layer, named in errors.

    Raises
    ------
    GeometryError
        The layer has no mesh, or a mesh is broken (see :func:`validate_mesh`).
    """
    if not records:
        raise GeometryError(f"{path}: the layer has no UsdGeomMesh prims to use as geometry")
    out: list[SurfaceMesh] = []
    seen: set[str] = set()
    for rec in records:
        name = str(rec["name"])
        where = f"{path} ({rec.get('prim', name)})"
        pts, tri, dropped = validate_mesh(name, rec["points"], rec["counts"], rec["indices"], where=where)
        base, k = name, 1
        while name in seen:
            name = f"{base}_{k}"
            k += 1
        seen.add(name)
        out.append(SurfaceMesh(name, pts, tri, str(rec.get("kind", "user")) or "user",
                               {"degenerate_dropped": dropped, "prim": rec.get("prim", "")},
                               source=f"{path}:{rec.get('prim', name)}"))
    return out
