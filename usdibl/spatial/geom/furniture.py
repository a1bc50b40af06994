"""Furniture: the points the room does not explain, as boxes and convex hulls.

The points inside the room that its faces do not explain are first *carved*: those in space
the capture positions saw through are dropped (:func:`free_space`, :mod:`.carving`; with
:data:`CARVE`). The rest are clustered (:func:`clusters`); a cluster that spans from the floor
to near the ceiling along a wall loses that wall's points (:func:`candidate_clusters`,
:func:`wall_points`). Each cluster becomes a box (:func:`cluster_box`; tables, cabinets) where
a box explains it within the tolerance, the convex hull of its points (Qhull, facets merged at
the tolerance) otherwise. Each box's seen faces are checked, and moved, by photo-consistency
(:mod:`.photo_sweep`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .carving import SightRays, carved, sight_rays
from .meshes import FACE_DIRS, ROOM_FACES, box_meshes, concat_meshes, hull_mesh
from .model import SurfaceMesh
from .photo_sweep import SWEEP_SPAN_VOXELS, accept_shift, confirmed, photo_sweep
from .face_sweep import viewpoint_positions
from .stereo import with_stereo_points

__all__ = ["RoomFrame", "FurnitureResult", "clusters", "box_surface_distance", "cluster_box", "furniture", "height_pieces",
           "grow_depth", "slab_evidence", "CLUSTER_CELL_TOLERANCES", "MIN_CLUSTER_POINTS", "PIECE_OF_STAT"]

#: Default clustering cell, in tolerances.
CLUSTER_CELL_TOLERANCES = 3.0
#: Fewest points of a cluster (or half the smallest plane, whichever is more).
MIN_CLUSTER_POINTS = 20
#: A cluster's box spans these percentiles of its points (robust to a few stray points).
BOX_PERCENTILES = (2, 98)
#: Furniture closer than this many tolerances to the floor rests on it (its bottom is never
#: seen)...
FLOOR_GAP_TOLERANCES = 4
#: ...and closer than this to a wall stands against it.
WALL_GAP_TOLERANCES = 3
#: A box thinner than this many tolerances along a horizontal axis was seen from one side only:
#: it is extended away from the capture, towards the wall behind...
ONE_SIDED_TOLERANCES = 3
#: ...by at most this much, metres (a piece of furniture's depth).
ONE_SIDED_DEPTH = 1.0
#: A cluster thinner than this many tolerances is a flat patch (a picture, a rug): a box one
#: tolerance thick; a photo-consistency move may not make a box thinner than this either.
THIN_TOLERANCES = 0.5
#: Fewest points of a remainder cluster to mesh as a convex hull (fewer: dropped).
MIN_HULL_POINTS = 8
#: A box face is moved only when at least this share of its sweep samples is seen.
MOVE_SUPPORT = 0.5
#: A cluster spanning at least this share of the room's height contains a wall's points: the
#: family's furniture is at most 1.2 m tall in rooms 2.5 - 3.6 m high (share <= 0.48); the
#: clusters along a wall span 0.6 - 0.9 of it (room family, quick sizes: seeds 6, 9 five such
#: clusters, 0.70 - 0.75; seed 0 of the third session: the cabinet and wall_zneg, 0.14 - 2.88 m).
WALL_SPAN_SHARE = 0.6
#: ...its points within this many tolerances of a wall it reaches are the wall's: those
#: clusters' points lie a median 2.7 - 5.2 tolerances (0.16 - 0.30 m) from the wall, the 90th
#: percentile 3.7 - 12 (the room explains two tolerances; carving takes the rest).
WALL_BAND_TOLERANCES = 6.0
#: The carving rays aim at each candidate cluster's bounds grown by this many clustering cells
#: (the space around it that its hull could reach).
CARVE_PAD_CELLS = 1.0
#: Whether the furniture step drops the candidates in space the capture saw through (the
#: default of :func:`furniture`'s ``carve``; docs/spatial_family.md, "Furniture: carving and
#: clusters").
CARVE = True
#: A cluster of stereo points (:func:`furniture`): its box spans these percentiles of them (2 - 98
#: left family seed 0's cabinet front 23 cm out), its bottom is at the floor within this many
#: tolerances (a side's lowest part is seen by few probes, from steep angles)...
STEREO_BOX_PERCENTILES = (5, 95)
STEREO_FLOOR_GAP_TOLERANCES = 8.0
#: ...and a point within this many tolerances of the box's surface is explained by it (the
#: stereo points on the family's furniture lie a median 2.4 - 3.9 cm from it, the 90th
#: percentile 9 - 10 cm: 1.5 - 1.7 tolerances; seeds 0 and 7, quick sizes).
STEREO_EXPLAINED_TOLERANCES = 2.0
#: A stereo cluster no box explains is split into pieces of one height before it becomes a
#: convex hull (:func:`height_pieces`): columns (a clustering cell square, seen from above) whose
#: tops differ by more than this many tolerances belong to different pieces. The hull of two
#: neighbouring boxes of different heights fills the space above the lower one (family seed 8:
#: a 0.69 m and a 1.15 m cabinet 12 cm apart, one hull over both, the test point 0.3 m above the
#: lower one inside it, 56 % off at full size); the stereo tops of one box lie within 1.5 - 1.7
#: tolerances of it (90th percentile, seeds 0 and 7), the family's neighbouring pieces differ by
#: 0.2 - 0.8 m (3 - 13 tolerances at quick sizes).
STEREO_SPLIT_TOLERANCES = 4.0
#: Whether :func:`furniture` splits such clusters. On: family seed 8 meets every target at full
#: size (over_box_0 56.4 -> 3.1 %), the quick family's false furniture volume falls 45.6 -> 44.6
#: m^3; at 64 px (`make test`'s small family) seed 13's split cluster left a floating box below
#: its light (its single-probe target lost) until a piece is dropped with its sibling that hides
#: the lamp (:data:`PIECE_OF_STAT`; docs/spatial_family.md, "Furniture and the switches at full
#: size").
STEREO_SPLIT = True
#: Whether a stereo box's vertical faces are grown through the space no probe sees through (away
#: from the views that see its front; :func:`grow_depth`; docs/spatial_family.md, "Box depth from
#: free space"). On: at full size family seed 9's boxes reach their true depth (over_box_1 12.6
#: -> 1.0 %; over_box_0 28.9 -> 2.5 % once the light check counts only the lines the probes saw
#: the lamp along), seed 0's cabinet (corner_3's geometry right); at quick size it grows 3 boxes
#: of 28 (false volume 45.6 -> 45.9 m^3). Both switches measured on the full-size family
#: (docs/spatial_family.md, "Furniture and the switches at full size").
GROW_DEPTH = True
#: ...by at most this much beyond its fitted depth, metres (the family's furniture is 0.3 - 1.2 m
#: deep; family seed 9's 1.2 m cabinet fitted 0.36 m deep at full size)...
GROW_MAX_M = 1.0
#: ...one slab of a clustering cell at a time, while rays from the capture positions find their
#: surface on the slab within this many tolerances of the box's top (the carving margin,
#: :data:`.carving.CARVE_MARGIN_TOLERANCES`: a surface's points scatter about a tolerance along
#: the ray; the stereo tops lie within 1.5 - 1.7 tolerances of the true one)...
GROW_BAND_TOLERANCES = 3.0
#: ...and fewer than this share of the rays that meet the slab see through it (their surface
#: below the top's band or beyond it): the carving rule (:func:`.carving.carved`: more rays
#: through a point than end at it).
GROW_FREE_SHARE = 0.5
#: A face no capture position lies beyond (its plane between the box and every position: the
#: back the probes never see) grows while fewer than this share of the slab's rays see through
#: it (:func:`grow_depth`). Over a box's true top behind its seen front the probe images' rays
#: find their surface through it 0.10 - 0.71 of the time (the top seen at a glancing angle, its
#: photo-consistency spread along the ray); past its true back, 0.80 - 0.87 (full size, family
#: seeds 9, 16, 19; docs/spatial_family.md, "Furniture tops at full size"): between the two. A
#: front's first slab (free floor by the seen face, 0.42 - 0.68) keeps :data:`GROW_FREE_SHARE`.
GROW_UNSEEN_FREE_SHARE = 0.75
#: Whether an unseen face uses :data:`GROW_UNSEEN_FREE_SHARE` (else :data:`GROW_FREE_SHARE`).
#: On: at full size seeds 19 (every target, over_box_0 17.6 -> 3.8 %) and 16 (over_box_1 11.8 ->
#: 2.2 %); seeds 0, 1, 7, 9, 14, 20 lose no target (seed 0 corner_3 69 -> 31 %); make
#: test's small family unchanged in its targets (docs/spatial_family.md, "Furniture tops at full size").
GROW_UNSEEN = True
#: Whether a face some capture position lies beyond (a front, a side seen) grows on evidence
#: that leaves out the surfaces inside the box grown so far (:func:`photo_evidence`'s ``box``).
#: Those positions see the free floor before the face; the rays they aim at the slab's top go on
#: to meet the box's own face just under its top, which counted as the slab's top: at full size
#: 11 seen faces of 9 rooms fitted within 3 - 12 cm of the truth grew a slab (15 cm) into free
#: space, their share 0.24 - 0.47 (family seed 0's cabinet front -1.81 -> -1.66 m, true -1.85). An unseen face keeps the
#: box's own top as evidence: its top is seen at a glancing angle, and a ray's surface found on
#: the box short of the slab is what tells a top that goes on (seeds 16, 19: with the box left
#: out there too, their backs stop after a slab, 0.8 and 0.6 m short); docs/spatial_family.md,
#: "A seen face's growth and its own box".
GROW_SEEN_OWN_BOX = True
#: A growing face stops where the through share of its next slab exceeds the share of the slab
#: before by more than this (None: never), even under the stop share. Over a box's true top the
#: share holds: a slab at least 80 % over it rose by at most 0.34 from the slab before; past
#: the true face, with the share still under the stop, it rose by 0.46 - 0.62 (full size, the
#: growth logs of all 18 furniture rooms: seeds 0 cabinet +X, 13 box_1 +Z, 20 box_0 +X, each a
#: slab, 15 - 17 cm, too far); between the two. docs/spatial_family.md, "A seen face's growth and
#: its own box".
GROW_JUMP: float | None = 0.4
#: Whether a stereo box seen from one side only (thinner than :data:`ONE_SIDED_TOLERANCES`)
#: gets its depth from the growth (:func:`_grown_one_sided`) rather than
#: :data:`ONE_SIDED_DEPTH`; the extension stands where the growth finds no evidence. Full size:
#: the family's two such boxes, seed 18 box_0 (0.82 m deep, extended to the wall: back 14 cm out)
#: grown to within 1 cm of its back, IoU 0.73 -> 0.82; seed 20 box_0 (0.51 m deep, extended to
#: 1.0 m) 0.47 -> 0.82 with :data:`GROW_JUMP`.
ONE_SIDED_GROW = True
#: The stats key of a furniture mesh cut from a stereo cluster by :func:`height_pieces`: the
#: index of that cluster (its pieces share it).
PIECE_OF_STAT = "stereo_piece_of"
#: A box's bottom is at the floor when within this of it, metres: that face is never seen.
_ON_FLOOR_EPS = 1e-9


@dataclass(frozen=True)
class RoomFrame:
    """The room as the fitting steps share it: frame, box (room frame, metres), tolerance."""

    world_from_room: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    tolerance: float


@dataclass
class FurnitureResult:
    """What the furniture step made and dropped (point counts)."""

    meshes: list[SurfaceMesh] = field(default_factory=list)
    boxes: int = 0
    remainders: int = 0
    dropped: int = 0
    sparse: int = 0
    unconfirmed: int = 0
    carved: int = 0
    wall: int = 0
    stereo: dict[str, Any] = field(default_factory=dict)


def clusters(points: NDArray, cell: float, min_points: int) -> list[NDArray]:
    """Indices of spatially connected groups (26-connected occupancy cells), largest first."""
    from scipy import ndimage

    if len(points) == 0:
        return []
    ijk = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    shape = ijk.max(axis=0) + 1
    occ = np.zeros(shape, bool)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    lab, nlab = ndimage.label(occ, structure=np.ones((3, 3, 3)))
    lp = lab[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    out = []
    for k in range(1, nlab + 1):
        idx = np.flatnonzero(lp == k)
        if len(idx) >= min_points:
            out.append(idx)
    return sorted(out, key=len, reverse=True)


def box_surface_distance(q: NDArray, lo: NDArray, hi: NDArray) -> NDArray:
    """Distance of room-frame points to the surface of the box [lo, hi]."""
    inside = np.all((q > lo) & (q < hi), axis=1)
    d_in = np.min(np.minimum(q - lo, hi - q), axis=1)
    d_out = np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0), axis=1)
    return np.where(inside, d_in, d_out)


def cluster_box(qc: NDArray, room: RoomFrame, centre: NDArray, percentiles: tuple[float, float] = BOX_PERCENTILES,
                floor_gap: float = FLOOR_GAP_TOLERANCES, one_sided_depth: float | None = ONE_SIDED_DEPTH
                ) -> tuple[NDArray, NDArray, list[str]]:
    """The box (room frame) of a cluster's points, snapped to the floor and walls it is near.

    Furniture rests on the floor and stands against walls: gaps of a few tolerances are closed.
    A box seen from one side only is extended away from the capture (``centre``, the median of
    all points), towards the wall behind, by ``one_sided_depth`` (None: not extended; still
    named in the returned list); a flat patch becomes a box one tolerance thick.
    """
    lo, hi, tol = room.lo, room.hi, room.tolerance
    blo = np.percentile(qc, percentiles[0], axis=0)
    bhi = np.percentile(qc, percentiles[1], axis=0)
    snapped = []
    for axis in range(3):
        if blo[axis] - lo[axis] < (floor_gap if axis == 1 else WALL_GAP_TOLERANCES) * tol:
            blo[axis] = lo[axis]
            snapped.append(f"{'xyz'[axis]}min")
        if hi[axis] - bhi[axis] < WALL_GAP_TOLERANCES * tol and axis != 1:
            bhi[axis] = hi[axis]
            snapped.append(f"{'xyz'[axis]}max")
    for axis in (0, 2):
        if bhi[axis] - blo[axis] < ONE_SIDED_TOLERANCES * tol:
            if one_sided_depth is None:
                pass
            elif np.median(qc[:, axis]) < centre[axis]:
                blo[axis] = max(lo[axis], bhi[axis] - one_sided_depth)
            else:
                bhi[axis] = min(hi[axis], blo[axis] + one_sided_depth)
            snapped.append(f"{'xyz'[axis]}extended")
    ext = bhi - blo
    if np.any(ext < THIN_TOLERANCES * tol):
        # a thin patch on its own (a picture, a rug): a flat box of the tolerance's thickness
        thin = int(np.argmin(ext))
        mid = 0.5 * (blo[thin] + bhi[thin])
        blo[thin], bhi[thin] = mid - 0.5 * tol, mid + 0.5 * tol
    return blo, bhi, snapped


def _refine_box(volume, room: RoomFrame, blo: NDArray, bhi: NDArray, bfaces: Sequence[str], threads: int | None
                ) -> tuple[NDArray, NDArray, dict[str, dict[str, float]]]:
    """Photo-consistency on a box's seen faces: each moved to a sharp minimum if the box stays a box."""
    bphoto: dict[str, dict[str, float]] = {}
    if volume is None or not len(volume):
        return blo, bhi, bphoto
    for face in bfaces:
        res = photo_sweep(volume, room.world_from_room, blo, bhi, face, False, span_voxels=SWEEP_SPAN_VOXELS,
                          threads=threads)
        axis, sign = FACE_DIRS[face]
        res["moved"] = accept_shift(res, volume.grid.voxel_size) and res["support"] > MOVE_SUPPORT
        res["confirmed"] = confirmed(res)
        if res["moved"]:
            new_lo, new_hi = blo.copy(), bhi.copy()
            if sign > 0:
                new_hi[axis] += res["shift"]
            else:
                new_lo[axis] += res["shift"]
            if np.all(new_hi - new_lo > THIN_TOLERANCES * room.tolerance):
                blo, bhi = new_lo, new_hi
            else:
                res["moved"] = False
        bphoto[face] = res
    return blo, bhi, bphoto


def _piece_stats(piece_of: int | None) -> dict[str, int]:
    """The stats entry naming the stereo cluster a piece was cut from (:func:`height_pieces`):
    the pieces of one cluster are one body of evidence, dropped together when one of them hides
    a light (:func:`usdibl.spatial.reprojection.seating.clear_lines_of_sight`)."""
    return {} if piece_of is None else {PIECE_OF_STAT: int(piece_of)}


def _box_mesh(out: FurnitureResult, room: RoomFrame, blo: NDArray, bhi: NDArray, bfaces: Sequence[str],
              support: int, frac: float, bphoto: Mapping[str, Any], snapped: Sequence[str],
              piece_of: int | None = None) -> None:
    """Append the mesh of one furniture box (its seen faces) to ``out``."""
    bm = box_meshes(blo, bhi, room.world_from_room, inward=False, faces=bfaces)
    pts, tri = concat_meshes([bm[f][:2] for f in bfaces])
    out.meshes.append(SurfaceMesh(f"box_{out.boxes:02d}", pts, tri, "box", {
        "support_points": int(support), "explained_fraction": frac, "lo_room": blo.tolist(),
        "hi_room": bhi.tolist(), "faces": list(bfaces), "photo": bphoto, "snapped": snapped,
        **_piece_stats(piece_of)}))
    out.boxes += 1


def slab_evidence(rays: SightRays, lo: NDArray, hi: NDArray, band: float, margin: float) -> tuple[int, int]:
    """What the rays say of the slab [lo, hi] (room frame) as the top of a box at ``hi[1]``:
    ``(top, through)``, how many rays find their surface in its footprint within ``band`` of
    that top, and how many see through it: their surface in the footprint more than ``band``
    below the top, or beyond the slab after crossing it below the top's band (more than
    ``margin`` before their surface)."""
    ok = np.isfinite(rays.depth)
    o, d, t = rays.origins[ok], rays.dirs[ok], rays.depth[ok]
    if not len(t):
        return 0, 0
    hit = o + t[:, None] * d
    foot = np.all((hit[:, [0, 2]] >= lo[[0, 2]]) & (hit[:, [0, 2]] <= hi[[0, 2]]), axis=1)
    top = foot & (np.abs(hit[:, 1] - hi[1]) <= band)
    below = foot & (hit[:, 1] < hi[1] - band)
    blo, bhi = lo.copy(), hi.copy()
    bhi[1] = hi[1] - band
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (blo - o) / d, (bhi - o) / d
        tn = np.maximum(np.nanmax(np.minimum(t0, t1), axis=1), 0.0)
        tf = np.nanmin(np.maximum(t0, t1), axis=1)
    crossed = (bhi[1] > blo[1]) & (tn < np.minimum(tf, t - margin))
    return int(np.count_nonzero(top & ~crossed)), int(np.count_nonzero(below | crossed))


def _limit(blo: NDArray, bhi: NDArray, room: RoomFrame, others: Sequence[tuple[NDArray, NDArray]], axis: int,
           sign: int) -> float:
    """How far the face of a box on side ``sign`` of ``axis`` may move: the room, the near face
    of another box it overlaps across, :data:`GROW_MAX_M`."""
    other = 2 - axis
    limit = room.lo[axis] if sign < 0 else room.hi[axis]
    for olo, ohi in others:
        if olo[other] < bhi[other] and ohi[other] > blo[other] and olo[1] < bhi[1] and ohi[1] > blo[1]:
            if sign < 0 and ohi[axis] <= blo[axis]:
                limit = max(limit, ohi[axis])
            elif sign > 0 and olo[axis] >= bhi[axis]:
                limit = min(limit, olo[axis])
    face = blo[axis] if sign < 0 else bhi[axis]
    return face + sign * min(max(sign * (limit - face), 0.0), GROW_MAX_M)


def photo_evidence(viewpoints, room: RoomFrame, lo: NDArray, hi: NDArray, step: float, band: float,
                   box: tuple[NDArray, NDArray] | None = None) -> tuple[int, int]:
    """:func:`slab_evidence` from the probe images: the rays of the capture positions above the
    top towards points on the slab's top (``step`` / 2 apart) and where each finds its surface
    photo-consistently (:func:`.stereo.sight_depths`; a room face that explains the ray is its
    surface): ``(top, through)``, the rays whose surface lies within ``band`` of the top's
    height over the slab (within half a ``step``; not on a wall: the box's fitted top may be a
    little high, and a shallow ray then finds the true top a slab or two on), and those whose surface lies beyond the point more
    than ``band`` below the top (the floor) or on a wall. A surface inside the footprint of
    ``box`` (the box grown so far, room frame) is not the slab's: the box's own top edge, or its
    front face just below the top when the slab is free floor before it, would count as top.
    """
    from .stereo import sight_depths

    h = 0.5 * step
    u = np.arange(lo[0] + 0.5 * h, hi[0], h)
    w = np.arange(lo[2] + 0.5 * h, hi[2], h)
    uu, ww = np.meshgrid(u if len(u) else [0.5 * (lo[0] + hi[0])], w if len(w) else [0.5 * (lo[2] + hi[2])])
    pts = np.stack([uu.ravel(), np.full(uu.size, hi[1]), ww.ravel()], axis=1)
    depth, dist = sight_depths(viewpoints, room.world_from_room, room.lo, room.hi, room.tolerance, pts)
    vq = viewpoint_positions(viewpoints) @ np.asarray(room.world_from_room, float)
    above = vq[:, 1] > hi[1] + room.tolerance
    depth, dist, vq = depth[above], dist[above], vq[above]
    ok = np.isfinite(depth)
    dirs = (pts[None] - vq[:, None]) / np.maximum(dist, 1e-12)[..., None]
    hit = vq[:, None] + np.where(ok, depth, 0.0)[..., None] * dirs
    wall = np.min(np.minimum(np.abs(hit[..., [0, 2]] - room.lo[[0, 2]]), np.abs(room.hi[[0, 2]] - hit[..., [0, 2]])),
                  axis=-1) <= band
    foot = np.all((hit[..., [0, 2]] >= lo[[0, 2]] - h) & (hit[..., [0, 2]] <= hi[[0, 2]] + h), axis=-1)
    if box is not None:   # the box's own surface is not evidence of the slab beside it
        foot &= ~np.all((hit[..., [0, 2]] > box[0][[0, 2]]) & (hit[..., [0, 2]] < box[1][[0, 2]]), axis=-1)
    top = ok & ~wall & foot & (np.abs(hit[..., 1] - hi[1]) <= band)
    through = ok & (wall | (hit[..., 1] < hi[1] - band)) & (depth > dist - band)
    return int(top.sum()), int(through.sum())


def _seen(views: NDArray | None, axis: int, sign: int, face: float) -> bool:
    """Whether some capture position ``views`` (room frame) lies beyond a box's face on side
    ``sign`` of ``axis``: it sees the space before that face."""
    if views is None or not len(views):
        return False
    return bool(np.any(sign * (np.asarray(views, dtype=np.float64)[:, axis] - face) > 0.0))


def _free_share(views: NDArray | None, axis: int, sign: int, face: float) -> float:
    """The through share that stops a growing face: :data:`GROW_UNSEEN_FREE_SHARE` for a face
    no capture position lies beyond (with :data:`GROW_UNSEEN`), else :data:`GROW_FREE_SHARE`."""
    if not GROW_UNSEEN or views is None or not len(views):
        return GROW_FREE_SHARE
    return GROW_FREE_SHARE if _seen(views, axis, sign, face) else GROW_UNSEEN_FREE_SHARE


def grow_depth(blo: NDArray, bhi: NDArray, room: RoomFrame,
               evidence: Callable[[NDArray, NDArray, tuple[NDArray, NDArray] | None], tuple[int, int]],
               others: Sequence[tuple[NDArray, NDArray]], *, step: float, views: NDArray | None = None
               ) -> tuple[NDArray, NDArray, dict[str, Any]]:
    """A box fitted to the points of the faces the capture saw, grown to its unseen extent.

    Each vertical face is moved outwards one slab (``step`` thick) at a time while the capture
    positions' rays see the box's top on the slab and fewer than :data:`GROW_FREE_SHARE` of
    those meeting it see through it (``evidence(lo, hi)`` of the slab: ``(top, through)`` ray
    counts, :func:`slab_evidence` or :func:`photo_evidence`; ``evidence(lo, hi, box)``, ``box``
    the box grown so far for a face some position lies beyond (:data:`GROW_SEEN_OWN_BOX`), else
    None), at most :data:`GROW_MAX_M`, never beyond the
    room or into another box ``others`` it overlaps across (:func:`_limit`). A face the probes
    see (its front; a back seen from behind) has free space before it and stays where it is.
    With :data:`GROW_UNSEEN` and the capture positions ``views`` (room frame), a face none of
    them lies beyond grows while fewer than :data:`GROW_UNSEEN_FREE_SHARE` of the rays see
    through (:func:`_free_share`). A face also stops where the share rises by more than
    :data:`GROW_JUMP` over the slab before.
    """
    info: dict[str, Any] = {"grown_m": {}}
    out_lo, out_hi = blo.copy(), bhi.copy()
    for axis in (0, 2):
        for sign in (-1, 1):
            face = blo[axis] if sign < 0 else bhi[axis]
            limit, new = _limit(blo, bhi, room, others, axis, sign), face
            share = _free_share(views, axis, sign, face)
            own = GROW_SEEN_OWN_BOX and _seen(views, axis, sign, face)
            last = None   # the through share of the slab accepted before
            while sign * (limit - new) >= 0.5 * step:
                nxt = new + sign * min(step, sign * (limit - new))
                slo, shi = blo.copy(), bhi.copy()
                slo[axis], shi[axis] = min(new, nxt), max(new, nxt)
                box = None
                if own:   # the box grown so far
                    box = (blo.copy(), bhi.copy())
                    box[0 if sign < 0 else 1][axis] = new
                top, through = evidence(slo, shi, box)
                if top == 0 or through >= share * (top + through):
                    break
                now = through / (top + through)
                if GROW_JUMP is not None and last is not None and now - last > GROW_JUMP:
                    break   # past the true face: over the top the share holds, beyond it it jumps
                new, last = nxt, now
            (out_lo if sign < 0 else out_hi)[axis] = new
            if new != face:
                info["grown_m"]["xyz"[axis] + "-+"[sign > 0]] = float(abs(new - face))
    return out_lo, out_hi, info


def _grown(blo: NDArray, bhi: NDArray, room: RoomFrame, volume, views: NDArray | None, viewpoints: Any,
           others: Sequence[tuple[NDArray, NDArray]], cell: float, threads: int | None
           ) -> tuple[NDArray, NDArray, dict[str, Any]]:
    """:func:`grow_depth` with the probe images' evidence (:func:`photo_evidence`) where
    ``viewpoints`` has them, else the carving rays' (:func:`.carving.sight_rays` cast at the
    space the box could grow into, itself grown by :data:`GROW_MAX_M` across); the box unchanged
    without either."""
    from .face_sweep import ProbeViews

    if not GROW_DEPTH:
        return blo, bhi, {}
    band = GROW_BAND_TOLERANCES * room.tolerance
    if isinstance(viewpoints, ProbeViews) and len(viewpoints):
        def evidence(lo: NDArray, hi: NDArray, box: tuple[NDArray, NDArray] | None) -> tuple[int, int]:
            return photo_evidence(viewpoints, room, lo, hi, cell, band, box=box)
    elif views is not None and len(views) and volume is not None and len(volume):
        rlo, rhi = blo.copy(), bhi.copy()
        rlo[[0, 2]] = np.maximum(room.lo[[0, 2]], blo[[0, 2]] - GROW_MAX_M)
        rhi[[0, 2]] = np.minimum(room.hi[[0, 2]], bhi[[0, 2]] + GROW_MAX_M)
        rays = sight_rays(volume, room.world_from_room, views, [(rlo, rhi)], threads=threads)

        def evidence(lo: NDArray, hi: NDArray, _box: tuple[NDArray, NDArray] | None) -> tuple[int, int]:
            return slab_evidence(rays, lo, hi, band, band)
    else:
        return blo, bhi, {}
    return grow_depth(blo, bhi, room, evidence, others, step=cell, views=views)


def _grown_one_sided(blo: NDArray, bhi: NDArray, tlo: NDArray, thi: NDArray,
                     grow: Callable[[NDArray, NDArray], tuple[NDArray, NDArray, dict[str, Any]]]
                     ) -> tuple[NDArray, NDArray, dict[str, Any]]:
    """``grow`` (:func:`_grown`) of a box ``blo``, ``bhi`` that :func:`cluster_box` extended
    from its thin extent ``tlo``, ``thi`` (seen from one side only) by :data:`ONE_SIDED_DEPTH`:
    with :data:`ONE_SIDED_GROW` the thin box is grown, and the extension stands only on a side
    the growth found no evidence to move."""
    if not ONE_SIDED_GROW:
        return grow(blo, bhi)
    glo, ghi, info = grow(tlo.copy(), thi.copy())
    for axis in (0, 2):
        if blo[axis] != tlo[axis] and glo[axis] == tlo[axis]:
            glo[axis] = blo[axis]
        if bhi[axis] != thi[axis] and ghi[axis] == thi[axis]:
            ghi[axis] = bhi[axis]
    return glo, ghi, info


def _stereo_box_grown(qc: NDArray, room: RoomFrame, centre: NDArray, box_args: tuple[tuple[float, float], float],
                      blo: NDArray, bhi: NDArray, snapped: list[str], **grow_kw: Any
                      ) -> tuple[NDArray, NDArray, list[str]]:
    """A stereo cluster's box ``blo``, ``bhi`` (:func:`cluster_box` of ``qc`` with ``box_args``:
    percentiles, floor gap) grown (:func:`_grown` with ``grow_kw``), from its thin extent where
    it was seen from one side only (:func:`_grown_one_sided`); ``snapped`` with a ``grown_<face>``
    per face that moved."""
    def grow(lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray, dict[str, Any]]:
        return _grown(lo, hi, room, **grow_kw)
    if any(name.endswith("extended") for name in snapped):
        thin = cluster_box(qc, room, centre, *box_args, one_sided_depth=None)[:2]
        glo, ghi, info = _grown_one_sided(blo, bhi, *thin, grow)
    else:
        glo, ghi, info = grow(blo, bhi)
    return glo, ghi, snapped + [f"grown_{k}" for k in info.get("grown_m", {})]


def free_space(q: NDArray, rest: NDArray, room: RoomFrame, volume, views: NDArray | None, *, cell: float,
               min_points: int, threads: int | None) -> NDArray[np.bool_]:
    """Which of the candidates ``q[rest]`` lie in space the capture positions ``views`` (room
    frame) saw through (:mod:`.carving`): rays cast towards the candidates' clusters only."""
    free = np.zeros(len(rest), bool)
    if views is None or not len(views) or volume is None or not len(volume) or not len(rest):
        return free
    pad = CARVE_PAD_CELLS * cell
    boxes = [(q[rest[cl]].min(axis=0) - pad, q[rest[cl]].max(axis=0) + pad) for cl in clusters(q[rest], cell, min_points)]
    if not boxes:
        return free
    rays = sight_rays(volume, room.world_from_room, views, boxes, threads=threads)
    return carved(q[rest], rays, voxel=float(volume.grid.voxel_size), tolerance=room.tolerance)


def wall_points(qc: NDArray, room: RoomFrame) -> NDArray[np.bool_]:
    """The points of a cluster that are a wall's (:data:`WALL_SPAN_SHARE`): where the cluster
    spans from the floor to near the ceiling, its points within :data:`WALL_BAND_TOLERANCES` of a
    wall it reaches are that wall's depth-from-focus spread, not furniture."""
    lo, hi, tol = room.lo, room.hi, room.tolerance
    out = np.zeros(len(qc), bool)
    blo = np.percentile(qc, BOX_PERCENTILES[0], axis=0)
    bhi = np.percentile(qc, BOX_PERCENTILES[1], axis=0)
    if bhi[1] - blo[1] < WALL_SPAN_SHARE * (hi[1] - lo[1]):
        return out
    band = WALL_BAND_TOLERANCES * tol
    for axis in (0, 2):
        if blo[axis] - lo[axis] < band:
            out |= qc[:, axis] - lo[axis] < band
        if hi[axis] - bhi[axis] < band:
            out |= hi[axis] - qc[:, axis] < band
    return out


def candidate_clusters(q: NDArray, rest: NDArray, room: RoomFrame, cell: float, min_points: int,
                       out: FurnitureResult) -> list[NDArray]:
    """The clusters of ``q[rest]`` (indices into ``q``), each without a wall's points
    (:func:`wall_points`; what is left is clustered again, each new cluster that rests on the
    floor is kept and takes back the wall band's points below its top and over its footprint:
    the back of a cabinet against the wall; one that does not is the wall's too). The wall's
    points are counted in ``out.wall``."""
    found = []
    band = WALL_BAND_TOLERANCES * room.tolerance
    for cl in clusters(q[rest], cell, min_points):
        idx = rest[cl]
        wall = wall_points(q[idx], room)
        if not wall.any():
            found.append(idx)
            continue
        keep, banded = idx[~wall], idx[wall]
        taken = np.zeros(len(banded), bool)
        for c in clusters(q[keep], cell, min_points):
            sub = keep[c]
            qs = q[sub]
            lo, hi = qs.min(axis=0) - room.tolerance, qs.max(axis=0) + room.tolerance
            hi[1] = np.percentile(qs[:, 1], BOX_PERCENTILES[1]) + room.tolerance
            for axis in (0, 2):   # towards a wall within the band's reach: the back of the piece
                if lo[axis] - room.lo[axis] < band:
                    lo[axis] = room.lo[axis]
                if room.hi[axis] - hi[axis] < band:
                    hi[axis] = room.hi[axis]
            if np.percentile(qs[:, 1], BOX_PERCENTILES[0]) - room.lo[1] >= FLOOR_GAP_TOLERANCES * room.tolerance:
                out.wall += len(sub)   # what stands against a wall rests on the floor: this is the wall's spread
                continue
            back = ~taken & np.all((q[banded] >= lo) & (q[banded] <= hi), axis=1)
            taken |= back
            found.append(np.concatenate([sub, banded[back]]))
        out.wall += int(np.count_nonzero(~taken))
    return found


def _two_heights(top: NDArray) -> float | None:
    """The threshold that splits column tops ``top`` into two classes with the largest
    between-class variance (Otsu 1979); None for fewer than two distinct tops."""
    t = np.sort(top)
    if len(t) < 2 or t[0] == t[-1]:
        return None
    k = np.arange(1, len(t))
    c = np.cumsum(t)
    m0, m1 = c[:-1] / k, (c[-1] - c[:-1]) / (len(t) - k)
    best = int(np.argmax(k * (len(t) - k) * (m1 - m0) ** 2))
    return 0.5 * (t[best] + t[best + 1])


def height_pieces(qc: NDArray, cell: float, step: float, min_points: int) -> list[NDArray]:
    """Indices of the pieces of one height of a cluster's points ``qc`` (room frame, y up): the
    points are binned into columns ``cell`` square (x, z) whose top is their highest point; the
    tops are split in two classes (:func:`_two_heights`) when the classes' mean tops differ by
    more than ``step``, and each class's 8-connected columns are a piece. Pieces of fewer than
    ``min_points`` are left out; fewer than two pieces left: the whole cluster, one piece."""
    from scipy import ndimage

    whole = [np.arange(len(qc))]
    ij = np.floor((qc[:, [0, 2]] - qc[:, [0, 2]].min(axis=0)) / cell).astype(np.int64)
    cols, col_of = np.unique(ij, axis=0, return_inverse=True)
    col_of = col_of.ravel()
    top = np.full(len(cols), -np.inf)
    np.maximum.at(top, col_of, qc[:, 1])
    cut = _two_heights(top)
    if cut is None or top[top > cut].mean() - top[top <= cut].mean() <= step:
        return whole
    pieces = []
    for high in (False, True):
        grid = np.zeros(cols.max(axis=0) + 1, bool)
        sel = (top > cut) == high
        grid[cols[sel, 0], cols[sel, 1]] = True
        lab, _ = ndimage.label(grid, structure=np.ones((3, 3)))
        col_lab = np.where(sel, lab[cols[:, 0], cols[:, 1]], 0)
        for g in np.unique(col_lab[sel]):
            pieces.append(np.flatnonzero(sel[col_of] & (col_lab[col_of] == g)))
    pieces = [x for x in pieces if len(x) >= min_points]
    return sorted(pieces, key=len, reverse=True) if len(pieces) >= 2 else whole


def _stereo_clusters(q: NDArray, rest: NDArray, stereo: NDArray | None, cell: float, min_points: int,
                     split: Callable[[NDArray], list[NDArray]] | None = None,
                     groups: list[int | None] | None = None) -> tuple[list[NDArray], NDArray]:
    """The clusters of the stereo points among ``rest`` (indices into ``q``; each cut by
    ``split`` when given), and the other candidates without those inside a stereo cluster's
    bounds grown by a ``cell`` (its own scattered depth-from-focus points). ``groups``, when
    given, receives for each cluster returned the index of the whole it was cut from (None for
    a cluster left whole)."""
    if stereo is None:
        return [], rest
    st, own = rest[stereo[rest]], rest[~stereo[rest]]
    found = [st[c] for c in clusters(q[st], cell, min_points)]
    inside = np.zeros(len(own), bool)
    for idx in found:
        lo, hi = q[idx].min(axis=0) - cell, q[idx].max(axis=0) + cell
        inside |= np.all((q[own] >= lo) & (q[own] <= hi), axis=1)
    if STEREO_SPLIT and split is not None:
        # after the bounds: the split changes how the stereo points are meshed, not which other
        # points are theirs (with the pieces' bounds, family seed 8 at 64 px kept 560 more
        # depth-from-focus points to carve, and a box by its hanging light became an emitter)
        cut = [split(idx) for idx in found]
        found = [piece for pieces in cut for piece in pieces]
        if groups is not None:
            groups.extend(g if len(pieces) > 1 else None for g, pieces in enumerate(cut) for _ in pieces)
    elif groups is not None:
        groups.extend([None] * len(found))
    return found, own[~inside]


def furniture(p: NDArray, q: NDArray, rest: NDArray, room: RoomFrame, volume, *, cell: float, min_points: int,
              room_density: float, box_explained: float, density_fraction: float, remainder: bool,
              threads: int | None, views: NDArray | None = None, carve: bool | None = None,
              viewpoints: Any = None) -> FurnitureResult:
    """Boxes and remainder hulls of the clusters of the points the room does not explain.

    With capture positions ``views`` (room frame) and ``carve``, the points in space the
    capture saw through are dropped first (:func:`free_space`; counted in ``carved``; ``carve``
    None: :data:`CARVE`). ``viewpoints`` (world positions, or :class:`.face_sweep.ProbeViews`)
    gives ``views`` when it is None; with images, the points plane-sweep stereo finds on them in
    front of the room faces are clustered on their own (:func:`.stereo.with_stereo_points`,
    :func:`_stereo_clusters`): they are never carved, and the other points inside a stereo
    cluster's bounds are its (depth from focus scatters a box's points; docs/
    spatial_family.md, "Furniture surfaces from the probe images"). Mixed into the other
    points, a few stereo points by a light joined the family's seed 1's ceiling halos into one
    4 - 8 m^3 box.
    """
    out = FurnitureResult()
    tol = room.tolerance
    centre = np.median(q, axis=0)
    if views is None and viewpoints is not None:
        views = viewpoint_positions(viewpoints) @ np.asarray(room.world_from_room, dtype=np.float64)
    p, q, rest, stereo, out.stereo = with_stereo_points(p, q, rest, room, viewpoints)

    def split(idx: NDArray) -> list[NDArray]:
        # a stereo cluster no box explains: its pieces of one height (STEREO_SPLIT_TOLERANCES;
        # one that a box explains is kept whole: a box's side seen from below tops out short of
        # its top, and its columns would make a second piece)
        blo, bhi, _ = cluster_box(q[idx], room, centre, STEREO_BOX_PERCENTILES, STEREO_FLOOR_GAP_TOLERANCES)
        if np.mean(box_surface_distance(q[idx], blo, bhi) <= STEREO_EXPLAINED_TOLERANCES * tol) >= box_explained:
            return [idx]
        return [idx[x] for x in height_pieces(q[idx], cell, STEREO_SPLIT_TOLERANCES * tol, min_points)]

    groups: list[int | None] = []
    st_clusters, rest = _stereo_clusters(q, rest, stereo, cell, min_points, split, groups)
    out.stereo["pieces"] = len(st_clusters)
    if CARVE if carve is None else carve:
        # the stereo points are visibility-aware already: only the others are carved
        free = free_space(q, rest, room, volume, views, cell=cell, min_points=min_points, threads=threads)
        out.carved = int(free.sum())
        rest = rest[~free]
    # the stereo clusters' bounds, which a growing box may not enter (wanted only with GROW_DEPTH)
    st_bounds = [(np.percentile(q[i], 5, axis=0), np.percentile(q[i], 95, axis=0))
                 for i in (st_clusters if GROW_DEPTH else [])]
    for k, idx in enumerate(st_clusters + candidate_clusters(q, rest, room, cell, min_points, out)):
        piece_of = groups[k] if k < len(groups) else None
        pct, gap, near = BOX_PERCENTILES, FLOOR_GAP_TOLERANCES, tol
        if stereo is not None and stereo[idx].all():
            pct, gap, near = STEREO_BOX_PERCENTILES, STEREO_FLOOR_GAP_TOLERANCES, STEREO_EXPLAINED_TOLERANCES * tol
        qc = q[idx]
        blo, bhi, snapped = cluster_box(qc, room, centre, pct, gap)
        frac = float(np.mean(box_surface_distance(qc, blo, bhi) <= near))
        bext = bhi - blo
        seen_area = bext[0] * bext[2] + 2.0 * bext[1] * (bext[0] + bext[2])  # top and sides
        if len(idx) < density_fraction * room_density * seen_area:
            # far sparser than real surfaces: scattered depth-from-focus outliers, not an object
            out.sparse += len(idx)
        elif frac >= box_explained:
            bfaces = [f for f in ROOM_FACES if not (f == "yneg" and blo[1] <= room.lo[1] + _ON_FLOOR_EPS)]
            # a stereo box's faces are not swept through the focal volume: its variance is what
            # failed on them (the top seen from above, the sides from below, in every voxel)
            blo, bhi, bphoto = ((blo, bhi, {}) if near > tol else _refine_box(volume, room, blo, bhi, bfaces, threads))
            if near > tol:   # a stereo box: as deep as the free space behind its seen faces allows
                blo, bhi, snapped = _stereo_box_grown(qc, room, centre, (pct, gap), blo, bhi, snapped, volume=volume, views=views,
                                                      viewpoints=viewpoints, others=st_bounds, cell=cell, threads=threads)
            if bphoto and not any(v.get("confirmed") for v in bphoto.values()):
                # no face of it is where the samples agree: not an object the capture saw
                out.unconfirmed += len(idx)
                continue
            _box_mesh(out, room, blo, bhi, bfaces, len(idx), frac, bphoto, snapped, piece_of)
        elif remainder and len(idx) >= MIN_HULL_POINTS:
            pts, tri = hull_mesh(p[idx], tol)
            out.meshes.append(SurfaceMesh(f"remainder_{out.remainders:02d}", pts, tri, "remainder", {
                "support_points": int(len(idx)), "box_explained_fraction": frac,
                "library": "scipy.spatial.ConvexHull (Qhull), facets merged within the tolerance",
                "simplification_error_m": tol, **_piece_stats(piece_of)}))
            out.remainders += 1
        else:
            out.dropped += len(idx)
    return out
