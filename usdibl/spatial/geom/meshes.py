"""Meshes of the model: rectangles with holes, box faces, convex hulls, the room's faces.

Room faces are named by their room-frame side (:data:`ROOM_FACE_NAMES`: ``yneg`` is the
floor); :func:`face_frame` gives the (origin, u, v) parameters every face is tessellated in,
which openings and texture atlases share.

References
----------
Barber, C. B., Dobkin, D. P., Huhdanpaa, H. (1996). The Quickhull algorithm for convex hulls.
ACM TOMS 22(4), 469-483.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import SurfaceMesh

__all__ = ["rectangle_mesh", "box_meshes", "face_frame", "face_rect", "hull_mesh", "concat_meshes",
           "room_face_mesh", "FACE_DIRS", "ROOM_FACES", "ROOM_FACE_NAMES", "ROOM_FACE_OF"]

#: Holes narrower than this in a face parameter (of [0, 1]) are empty: not cut.
_EMPTY_HOLE = 1e-9


def rectangle_mesh(origin: ArrayLike, u: ArrayLike, v: ArrayLike,
                   holes: Sequence[tuple[float, float, float, float]] = ()) -> tuple[NDArray, NDArray]:
    """Triangles of the rectangle ``origin + s u + t v`` (s, t in [0, 1]) minus holes.

    ``holes`` are (s0, s1, t0, t1) rectangles in the same parameters. The rectangle is cut
    along every hole edge into a grid of cells; cells inside a hole are dropped. Triangles are
    wound so their normal is ``u x v``.

    Returns
    -------
    points : (V, 3) float64
    faces : (F, 3) int32
    """
    o, uu, vv = (np.asarray(x, dtype=np.float64).reshape(3) for x in (origin, u, v))
    ss = {0.0, 1.0}
    tt = {0.0, 1.0}
    hs = []
    for s0, s1, t0, t1 in holes:
        s0, s1 = max(0.0, min(s0, s1)), min(1.0, max(s0, s1))
        t0, t1 = max(0.0, min(t0, t1)), min(1.0, max(t0, t1))
        if s1 - s0 <= _EMPTY_HOLE or t1 - t0 <= _EMPTY_HOLE:
            continue
        ss.update((s0, s1))
        tt.update((t0, t1))
        hs.append((s0, s1, t0, t1))
    s = np.array(sorted(ss))
    t = np.array(sorted(tt))
    grid = o + s[None, :, None] * uu + t[:, None, None] * vv  # (nt, ns, 3)
    ns = len(s)
    faces = []
    for j in range(len(t) - 1):
        for i in range(ns - 1):
            sc, tc = 0.5 * (s[i] + s[i + 1]), 0.5 * (t[j] + t[j + 1])
            if any(s0 < sc < s1 and t0 < tc < t1 for s0, s1, t0, t1 in hs):
                continue
            a, b, c, d = j * ns + i, j * ns + i + 1, (j + 1) * ns + i + 1, (j + 1) * ns + i
            faces.append((a, b, c))
            faces.append((a, c, d))
    pts = grid.reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    used = np.unique(f)
    remap = np.full(len(pts), -1, np.int64)
    remap[used] = np.arange(len(used))
    return pts[used], remap[f].astype(np.int32)


#: The room's faces in the order they are meshed (floor, ceiling, walls).
ROOM_FACES = ("yneg", "ypos", "xneg", "xpos", "zneg", "zpos")
#: box face (room-frame side) -> (axis, sign of the outward normal)
FACE_DIRS = {"xneg": (0, -1), "xpos": (0, 1), "yneg": (1, -1), "ypos": (1, 1), "zneg": (2, -1), "zpos": (2, 1)}


def face_rect(lo: NDArray, hi: NDArray, axis: int, sign: int, inward: bool) -> tuple[NDArray, NDArray, NDArray]:
    """Origin, u, v (room frame) of a face of the box [lo, hi] on side (axis, sign).

    The face's normal u x v points along ``sign`` on ``axis`` (outward), or against it
    (``inward``, the room seen from inside). Vertical faces have v = +up.
    """
    n = np.zeros(3)
    n[axis] = float(sign) * (-1.0 if inward else 1.0)
    if axis == 1:
        ev = np.array([0.0, 0.0, -1.0]) if n[1] > 0 else np.array([0.0, 0.0, 1.0])
        eu = np.cross(ev, n)
    else:
        ev = np.array([0.0, 1.0, 0.0])
        eu = np.cross(ev, n)
    ext = hi - lo
    origin = np.where(eu + ev > 0, lo, hi).astype(np.float64)
    origin[axis] = hi[axis] if sign > 0 else lo[axis]
    return origin, eu * float(np.abs(eu) @ ext), ev * float(np.abs(ev) @ ext)


def box_meshes(lo: ArrayLike, hi: ArrayLike, world_from_room: ArrayLike, *, inward: bool,
               faces: Sequence[str] = tuple(FACE_DIRS), holes: Mapping[str, Sequence] | None = None
               ) -> dict[str, tuple[NDArray, NDArray, NDArray]]:
    """Rectangle meshes of box faces, in world coordinates.

    Returns ``{face: (points (V, 3), faces (F, 3), normal (3,))}`` for the requested faces
    (``xneg`` ... ``zpos`` in the room frame); ``inward`` winds them to face into the box (a
    room), else out of it (furniture). ``holes`` maps a face to (s0, s1, t0, t1) openings in
    that face's (u, v) parameters.
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    r = np.asarray(world_from_room, dtype=np.float64)
    out = {}
    for name in faces:
        axis, sign = FACE_DIRS[name]
        o, u, v = face_rect(lo, hi, axis, sign, inward)
        pts, tri = rectangle_mesh(o, u, v, (holes or {}).get(name, ()))
        n = np.cross(u, v)
        out[name] = (pts @ r.T, tri, (n / np.linalg.norm(n)) @ r.T)
    return out


def face_frame(lo: ArrayLike, hi: ArrayLike, face: str, inward: bool) -> tuple[NDArray, NDArray, NDArray]:
    """(origin, u, v) in the room frame of a box face, as :func:`box_meshes` tessellates it."""
    axis, sign = FACE_DIRS[face]
    return face_rect(np.asarray(lo, float), np.asarray(hi, float), axis, sign, inward)


#: room face (room-frame side) -> mesh name
ROOM_FACE_NAMES = {"yneg": "floor", "ypos": "ceiling", "xneg": "wall_xneg", "xpos": "wall_xpos",
                   "zneg": "wall_zneg", "zpos": "wall_zpos"}
#: room mesh name -> room face (room-frame side)
ROOM_FACE_OF = {v: k for k, v in ROOM_FACE_NAMES.items()}


def room_face_mesh(lo: NDArray, hi: NDArray, r: NDArray, face: str, holes: Sequence[tuple[float, float, float, float]],
                   stats: Mapping[str, Any]) -> SurfaceMesh:
    """The mesh of one room face (seen from inside), with openings (s0, s1, t0, t1) cut."""
    pts, tri, n = box_meshes(lo, hi, r, inward=True, faces=(face,), holes={face: list(holes)})[face]
    return SurfaceMesh(ROOM_FACE_NAMES[face], pts, tri, "room",
                       {**dict(stats), "normal": n.tolist(), "face": face, "openings": [list(h) for h in holes]})


def hull_mesh(points: NDArray, tolerance: float) -> tuple[NDArray, NDArray]:
    """Convex hull (Qhull) with facets merged within the tolerance; outward triangles."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(points, qhull_options=f"Qt C{tolerance:.6g}")
    except (QhullError, ValueError):
        hull = ConvexHull(points, qhull_options="Qt QJ")
    used = np.unique(hull.simplices)
    remap = np.full(len(points), -1, np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices]
    pts = points[used]
    # wind outward: the facet equation's normal points out
    p = pts[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", n, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return pts, faces.astype(np.int32)


def concat_meshes(parts: Sequence[tuple[NDArray, NDArray]]) -> tuple[NDArray, NDArray]:
    """One mesh (points, int32 faces) of several, the face indices offset."""
    pts, faces, off = [], [], 0
    for p, f in parts:
        pts.append(p)
        faces.append(f + off)
        off += len(p)
    return np.concatenate(pts), np.concatenate(faces).astype(np.int32)
