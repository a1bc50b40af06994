"""Fitting the model: only as detailed as the points require.

:func:`fit_geometry` runs, in order:

1. sequential RANSAC for planes on the merged cloud (:func:`~.planes.ransac_planes`);
2. the Manhattan frame of the room: up axis from the capture, yaw from the vertical planes
   (:func:`~.planes.manhattan_frame`);
3. the room: the enclosing box of the extreme well-supported planes per room axis
   (:func:`room_box`);
4. photo-consistency: each face swept along its normal through the focal volume (depth from
   focus, +-3 voxels; :func:`photo_sweep`) is *confirmed* where the sweep has a clear minimum
   and *moved* to it when the minimum is sharp and at least a voxel away (smaller corrections
   are below what the synthetic aperture resolves; the least-squares plane through thousands
   of points is better there);
5. furniture: the points the room does not explain are clustered (:func:`clusters`); a cluster
   a box explains within the tolerance becomes a box (tables, cabinets), one no box explains
   the convex hull of its points (Qhull, facets merged at the tolerance).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.

Fischler, M. A., Bolles, R. C. (1981). Random sample consensus. Comm. ACM 24(6), 381-395.
"""
from __future__ import annotations

import logging
import math
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import GeometryError
from .furniture import (CLUSTER_CELL_TOLERANCES, MIN_CLUSTER_POINTS, FurnitureResult, RoomFrame,
                        box_surface_distance, cluster_box, clusters, furniture)
from .meshes import FACE_DIRS, ROOM_FACES, room_face_mesh
from .model import SOURCE_FOCAL, Plane, PointCloud, SceneGeometry, SurfaceMesh
from . import face_sweep
from .face_sweep import ProbeViews, sweep_sure_walls, sweep_unsure_sides, viewpoint_positions
from .photo_sweep import MOVE_CONTRAST, accept_shift, confirmed, photo_sweep
from .planes import manhattan_frame, ransac_planes
from .room_faces import UP_AXIS, side_faces, volume_edge_points

__all__ = ["fit_geometry", "room_box", "photo_sweep", "accept_shift", "clusters", "box_surface_distance",
           "cluster_box", "ROOM_FACES", "RoomFrame", "MOVE_CONTRAST"]

log = logging.getLogger(__name__)

# -- tolerances and plane support
#: With depth-from-focus points the tolerance is at least this many voxels: depth from focus is
#: good to about a voxel, and a tolerance below that would split one surface into several.
FOCAL_TOLERANCE_VOXELS = 0.6
#: Default smallest plane: this many points...
MIN_PLANE_POINTS = 30
#: ...or this share of the cloud, whichever is more (a denser cloud needs more to be a surface).
MIN_PLANE_FRACTION = 0.003
#: Where no plane the capture saw bounds a side, the room ends at these percentiles of the points
#: (the extreme 0.5% on each side are outliers); the side is named ``unsupported`` and ``unsure``.
#: The choice of the face plane itself: :mod:`.room_faces`.
EXTREME_PERCENTILES = (0.5, 99.5)
#: A face plane is unsure when at least this many times its support in depth-from-focus points
#: found no surface before the focal volume's edge beyond it: the volume ends inside the room
#: there. On the family (24 rooms, quick sizes) the faces within 10 cm of the truth have 0.0 - 1.6
#: times (one ceiling of 32 points 3.9), the faces the volume cuts 1 - 3 m short 2.5 - 8.3.
EDGE_BEYOND_RATIO = 2.0
#: Whether such a face is moved out to where the volume ends. No: on the family that helped the
#: walls (0.3 - 0.6 m closer in 4 rooms) but put two textureless ceilings 1.1 - 2.3 m too high
#: (rays that find no minimum there met no texture, not free space); the face is flagged instead.
EXTEND_TO_VOLUME_END = False
#: Smallest room extent per axis, in tolerances: less is not a room.
MIN_ROOM_TOLERANCES = 3
#: Points within this many tolerances of the room's surface (but not within one) are its noise,
#: not furniture.
NOISE_TOLERANCES = 2.0

# -- photo-consistency sweep (the sweep itself: .photo_sweep; the furniture: .furniture)
#: Whether the sweep may move a room face (furniture faces it still moves). On the family (24
#: rooms, quick sizes; docs/spatial_family.md) it moved 8 faces of planes the probes saw: 2 closer
#: to the truth (by 0.09 and 0.13 m), 6 away from it (by 0.10 - 0.27 m; contrasts 2.7 - 44, none
#: separates them): the plane through hundreds of points is the better estimate of a wall.
MOVE_ROOM_FACES = False
#: Smallest room area divided by, m^2 (a degenerate room has no density, not a division by zero).
_AREA_EPS = 1e-9


def _fit_tolerance(cloud: PointCloud, tolerance: float, volume) -> float:
    """The tolerance used: the given one, at least :data:`FOCAL_TOLERANCE_VOXELS` with focal points."""
    tol = float(tolerance)
    if not (math.isfinite(tol) and tol > 0):
        raise GeometryError(f"tolerance must be a positive length, got {tolerance!r}")
    if volume is not None and len(volume) and np.any(cloud.source == SOURCE_FOCAL):
        # depth from focus is good to about a voxel: a tolerance below that would split surfaces
        tol = max(tol, FOCAL_TOLERANCE_VOXELS * float(volume.grid.voxel_size))
    return tol


def _volume_end(edge_points: NDArray, axis: int, side: int, val: float) -> float:
    """Where the focal volume ends beyond ``val`` on one side of a room axis: the extreme
    percentile of the edge points beyond it."""
    e = edge_points[:, axis]
    e = e[e > val] if side else e[e < val]
    return float(np.percentile(e, EXTREME_PERCENTILES[side])) if len(e) else val


def room_box(q: NDArray, planes: Sequence[Plane], r: NDArray, snap_deg: float, tol: float, source_name: str, *,
             views: NDArray | None = None, edge_points: NDArray | None = None
             ) -> tuple[NDArray, NDArray, dict[str, Any]]:
    """The room box (room frame): on each side of each axis the outermost strong plane that
    the capture positions ``views`` (room frame) see (:func:`~.room_faces.side_faces`).

    A side without such a plane ends at the :data:`EXTREME_PERCENTILES` of the points there;
    it is named in ``unsupported`` and explained in ``unsure`` (with how many of
    ``edge_points``, the depth-from-focus points dropped at the focal volume's edge, lie
    beyond it: the room may go on past what the volume holds). Points outside the box are
    outliers (``outside_fraction``): they never move a face.

    Raises
    ------
    GeometryError
        The box is thinner than :data:`MIN_ROOM_TOLERANCES` tolerances on some axis.
    """
    chosen, evidence = side_faces(q, planes, r, snap_deg, tol, views)
    lo = np.zeros(3)
    hi = np.zeros(3)
    unsupported: list[str] = []
    unsure: list[str] = []
    for (axis, side), c in sorted(chosen.items()):
        name = f"{'xyz'[axis]}{('min', 'max')[side]}"
        val = c.offset if c is not None else float(np.percentile(q[:, axis], EXTREME_PERCENTILES[side]))
        beyond = 0 if edge_points is None or not len(edge_points) else int(np.count_nonzero(
            edge_points[:, axis] > val if side else edge_points[:, axis] < val))
        evidence["faces"][name]["edge_points_beyond"] = beyond
        if c is not None and beyond >= EDGE_BEYOND_RATIO * c.support:
            # the rays on this side mostly crossed the whole volume without meeting a surface
            edge_val = _volume_end(edge_points, axis, side, val)
            unsure.append(f"{name}: {beyond} depth-from-focus points at the focal volume's edge lie beyond its plane "
                          f"({val:.2f} m, {c.support} points): the volume may end inside the room there (it ends at "
                          f"{edge_val:.2f} m)" + (", used" if EXTEND_TO_VOLUME_END else ""))
            if EXTEND_TO_VOLUME_END:
                val = edge_val
        if c is None:
            unsupported.append(name)
            sides = [f"{t['offset']:.2f} m" for t in evidence["faces"][name]["tried"] if t.get("rejected")]
            unsure.append(f"{name}: no plane the capture saw there; the room ends at its extreme points "
                          f"({val:.2f} m)" + (f", and {beyond} depth-from-focus points at the focal volume's edge lie "
                                              "beyond: the room may go on past what the volume holds" if beyond else "")
                          + (f"; the plane(s) at {', '.join(sides)} are not the wall (furniture sides, or surfaces the floor and ceiling run past)" if sides else ""))
        (hi if side else lo)[axis] = val
    if np.any(hi - lo < MIN_ROOM_TOLERANCES * tol):
        raise GeometryError(f"{source_name}: the points do not enclose a room "
                            f"(extent {np.round(hi - lo, 3).tolist()} m)")
    if unsupported:
        log.warning("%s: no plane the capture saw supports the room side(s) %s; used the extreme points there",
                    source_name, ", ".join(unsupported))
    outside = float(np.mean(np.any((q < lo - tol) | (q > hi + tol), axis=1)))
    return lo, hi, {"unsupported": unsupported, "unsure": unsure, "planes": len(planes),
                    "unsnapped_planes": evidence["unsnapped"], "face_evidence": evidence["faces"],
                    "outside_fraction": outside}


def _refine_room(volume, r: NDArray, lo: NDArray, hi: NDArray, threads: int | None) -> dict[str, dict[str, float]]:
    """Photo-consistency on the room's faces: each moved to its sharpest offset (lo, hi in place)."""
    photo: dict[str, dict[str, float]] = {}
    if volume is None or not len(volume):
        return photo
    for face in ROOM_FACES:
        res = photo_sweep(volume, r, lo, hi, face, True, threads=threads)
        axis, sign = FACE_DIRS[face]
        res["moved"] = MOVE_ROOM_FACES and accept_shift(res, volume.grid.voxel_size)
        if res["moved"]:
            if sign > 0:
                hi[axis] += res["shift"]
            else:
                lo[axis] += res["shift"]
        res["confirmed"] = confirmed(res)
        photo[face] = res
    return photo


def _room_meshes(q: NDArray, room: RoomFrame, explained: NDArray, photo: Mapping[str, Mapping]) -> list[SurfaceMesh]:
    """The six room faces, each with the points on it and its sweep."""
    lo, hi, tol = room.lo, room.hi, room.tolerance
    meshes = []
    for face in ROOM_FACES:
        axis, sign = FACE_DIRS[face]
        on_face = explained & (np.abs(q[:, axis] - (hi[axis] if sign > 0 else lo[axis])) <= tol)
        meshes.append(room_face_mesh(lo, hi, room.world_from_room, face, (),
                                     {"support_points": int(on_face.sum()), "photo": photo.get(face, {})}))
    return meshes


def _fit_room(q: NDArray, planes: Sequence[Plane], r: NDArray, snap_deg: float, tol: float, tol_given: float, volume,
              threads: int | None, source_name: str, viewpoints: Any = None, edge_points: NDArray | None = None
              ) -> tuple[RoomFrame, dict[str, Any], NDArray, NDArray, list[SurfaceMesh]]:
    """The room: its box refined by photo-consistency, stats, each point's distance to it, which
    points it explains, and its face meshes (``edge_points``: room frame, see :func:`room_box`;
    ``viewpoints``: world positions, or :class:`.face_sweep.ProbeViews`, whose images then place
    the sides the points leave unsure, :func:`.face_sweep.sweep_unsure_sides`)."""
    pos = viewpoint_positions(viewpoints)
    views = None if pos is None else pos @ r
    lo, hi, room_stats = room_box(q, planes, r, snap_deg, tol, source_name, views=views, edge_points=edge_points)
    room_stats.update(tolerance_used=tol, tolerance_given=tol_given)
    room_stats.update(planes_min=lo.tolist(), planes_max=hi.tolist(),   # before photo-consistency
                      volume_edge_points_dropped=0 if edge_points is None else len(edge_points))
    if isinstance(viewpoints, ProbeViews) and len(viewpoints) and room_stats["unsure"]:
        sweep_unsure_sides(viewpoints, r, lo, hi, room_stats, np.median(views, axis=0), tol)
    if isinstance(viewpoints, ProbeViews) and len(viewpoints) and face_sweep.SWEEP_SURE_WALLS:
        sweep_sure_walls(viewpoints, r, lo, hi, room_stats, tol, UP_AXIS)
    photo = _refine_room(volume, r, lo, hi, threads)
    room_stats["photo"] = {f: {k: v for k, v in res.items() if k in ("shift", "contrast", "moved", "support")}
                           for f, res in photo.items()}
    room = RoomFrame(r, lo, hi, tol)
    d_room = box_surface_distance(q, lo, hi)
    explained = d_room <= tol
    room_stats.update({"explained_fraction": float(explained.mean()),
                       "median_distance": (float(np.median(d_room[explained])) if explained.any()
                                           else float("nan"))})
    return room, room_stats, d_room, explained, _room_meshes(q, room, explained, photo)


def _room_density(room: RoomFrame, explained: NDArray) -> float:
    """Points per square metre on the room's faces (what a real surface's density is here)."""
    ext_room = room.hi - room.lo
    room_area = 2.0 * (ext_room[0] * ext_room[1] + ext_room[1] * ext_room[2] + ext_room[0] * ext_room[2])
    return float(explained.sum()) / max(room_area, _AREA_EPS)


def _unexplained(q: NDArray, room: RoomFrame, d_room: NDArray, explained: NDArray) -> tuple[NDArray, int]:
    """Indices of the points inside the room that it does not explain (furniture candidates), and
    how many points are the room's noise (near its surface but not on it)."""
    lo, hi, tol = room.lo, room.hi, room.tolerance
    rest = np.flatnonzero(np.all((q > lo + tol) & (q < hi - tol), axis=1) & (d_room > NOISE_TOLERANCES * tol))
    return rest, int(np.count_nonzero(~explained & (d_room <= NOISE_TOLERANCES * tol)))


def _planes_and_frame(p: NDArray, tol: float, min_in: int, up: ArrayLike, snap_deg: float, seed: int,
                      source_name: str) -> tuple[list[Plane], NDArray, dict[str, Any]]:
    """Steps 1 and 2: the planes, and the room frame (world_from_room) they give with ``up``."""
    planes = ransac_planes(p, tol, min_inliers=min_in, seed=seed)
    if not planes:
        raise GeometryError(f"{source_name}: no plane explains {min_in} or more of the {len(p)} points within "
                            f"{tol} m; cannot fit geometry - raise --tolerance or give --user-geometry")
    r, frame_stats = manhattan_frame(planes, np.asarray(up, dtype=np.float64).reshape(3), snap_deg)
    return planes, r, frame_stats


def _drop_volume_edge(cloud: PointCloud, volume, source_name: str) -> tuple[NDArray, NDArray]:
    """The points kept and the depth-from-focus points dropped at the focal volume's edge (a
    truncated aperture's variance is least there: not a surface; :data:`.room_faces.EDGE_VOXELS`)."""
    p = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise GeometryError(f"{source_name}: the point cloud is empty (no SfM points and no focal-volume points); "
                            "cannot fit geometry - give ordinary frames, a denser capture, or --user-geometry")
    edge = np.zeros(len(p), bool)
    if volume is not None and len(volume):
        edge = (np.asarray(cloud.source) == SOURCE_FOCAL) & volume_edge_points(p, volume)
    if edge.all():
        raise GeometryError(f"{source_name}: every depth-from-focus point lies at the focal volume's edge; "
                            "cannot fit geometry - give ordinary frames, a larger --max-distance or --user-geometry")
    return p[~edge], p[edge]


def _geometry_stats(frame_stats: Mapping[str, Any], room_stats: Mapping[str, Any], furniture: FurnitureResult,
                    points: int, tol: float, room_noise: int, lo: NDArray, hi: NDArray) -> dict[str, Any]:
    """What :func:`fit_geometry` measured (its ``stats``)."""
    return {"frame": frame_stats, "room": room_stats, "boxes": furniture.boxes, "remainders": furniture.remainders,
            "points": int(points), "tolerance": tol, "unexplained_points_dropped": int(furniture.dropped),
            "room_noise_points": int(room_noise), "sparse_cluster_points_dropped": int(furniture.sparse),
            "unconfirmed_box_points_dropped": int(furniture.unconfirmed),
            "carved_points_dropped": int(furniture.carved), "wall_points_dropped": int(furniture.wall),
            "stereo": furniture.stereo,
            "room_min": lo.tolist(), "room_max": hi.tolist()}


def fit_geometry(
    cloud: PointCloud,
    *,
    tolerance: float = 0.05,
    up: ArrayLike = (0.0, 1.0, 0.0),
    volume=None,
    snap_deg: float = 12.0,
    min_inliers: int | None = None,
    cluster_cell: float | None = None,
    box_explained: float = 0.7,
    density_fraction: float = 0.2,
    remainder: bool = True,
    seed: int = 0,
    threads: int | None = None,
    source_name: str = "capture",
    viewpoints: ArrayLike | None = None,
) -> SceneGeometry:
    """Model only what the points require: the room box, furniture boxes, remainder hulls.

    Parameters
    ----------
    cloud : PointCloud
        Surface points (SfM, focal or both).
    tolerance : float
        How far (m) a point may be from a surface that explains it; RANSAC inlier distance.
    up : (3,) array_like
        World up (the capture's up axis).
    volume : FocalVolume, optional
        Used to confirm or move faces by photo-consistency and to find openings.
    snap_deg : float
        Planes within this angle of a room axis are snapped to it.
    min_inliers : int, optional
        Smallest plane (default max(30, 0.3% of the points)).
    cluster_cell : float, optional
        Cell size for clustering the points the room does not explain (default 3 x tolerance).
    box_explained : float
        A cluster becomes a box when at least this fraction of its points lies within the
        tolerance of the box's surface; otherwise it is meshed as a convex hull (when
        ``remainder``) or left out.
    density_fraction : float
        A cluster with fewer points per square metre of its box's top and sides than this
        fraction of the room faces' density is scattered outliers, not an object: dropped.
    source_name : str
        Named in errors (the capture's manifest path).
    viewpoints : (V, 3) array_like or ProbeViews, optional
        Capture positions (world): room faces are planes they see (:mod:`.room_faces`); a
        :class:`.face_sweep.ProbeViews` adds their images, which place the sides the points leave unsure.

    Returns
    -------
    SceneGeometry

    Raises
    ------
    GeometryError
        No points, or no room can be found from them.

    Notes
    -----
    With focal-volume points the tolerance is at least 0.6 voxel (``stats["room"]["tolerance_used"]``).
    """
    tol, tol_given = _fit_tolerance(cloud, tolerance, volume), float(tolerance)
    p, p_edge = _drop_volume_edge(cloud, volume, source_name)
    min_in = int(min_inliers) if min_inliers is not None else max(MIN_PLANE_POINTS, int(MIN_PLANE_FRACTION * len(p)))
    planes, r, frame_stats = _planes_and_frame(p, tol, min_in, up, snap_deg, seed, source_name)
    q = p @ r  # room frame
    room, room_stats, d_room, room_explained, meshes = _fit_room(
        q, planes, r, snap_deg, tol, tol_given, volume, threads, source_name, viewpoints, p_edge @ r)
    rest, room_noise = _unexplained(q, room, d_room, room_explained)
    furn = furniture(p, q, rest, room, volume,
                     cell=float(cluster_cell) if cluster_cell is not None else CLUSTER_CELL_TOLERANCES * tol,
                     min_points=max(MIN_CLUSTER_POINTS, min_in // 2),
                     room_density=_room_density(room, room_explained),
                     box_explained=box_explained, density_fraction=density_fraction, remainder=remainder,
                     threads=threads, viewpoints=viewpoints)
    lo, hi = room.lo, room.hi
    log.info("geometry: room %s..%s (room frame), %d boxes, %d remainder meshes",
             np.round(lo, 3).tolist(), np.round(hi, 3).tolist(), furn.boxes, furn.remainders)
    return SceneGeometry(tuple(meshes + furn.meshes), r, lo, hi, (),
                         _geometry_stats(frame_stats, room_stats, furn, len(p), tol, room_noise, lo, hi))
