"""Which plane is the room's face on each side: evidence from the room's surfaces, or "unsure".

The room box used to end, on each axis, at the outermost plane with a quarter of the axis's
best support, and where the planes did not enclose 90 % of the points, at the extreme points.
On the room family (docs/spatial_family.md, "The room-box fit") that put faces metres off:

- depth-from-focus points pile up where the rays leave the focal volume (the photo-consistency
  of a truncated aperture has its minimum at the edge): they made planes and percentiles at
  the volume's bounds (ceilings 1 - 2 m too high, walls at the edge of a grid that ends inside
  the room);
- a ceiling without texture gives a second, weaker layer of minima 0.2 - 0.4 m behind it,
  strong enough to be the "outermost strong plane";
- a wall with windows has fewer points than the opposite wall, and the share of the axis's best
  plane dropped it.

So each side of each room axis is judged alone (:func:`side_faces`): its candidates are the
planes snapped to the axis on that side of the capture; the strong ones (a quarter of the
side's best, :data:`SIDE_SUPPORT_SHARE`) are tried from the outside in, and one is the face
only if its points are *visible* from the capture positions (:func:`visible_share`): a point
behind a nearer surface the capture saw (the segment from every viewpoint to it crosses a
nearer plane of the side where that plane has points) is not a surface the probes saw. A side
with no such plane ends at its extreme points and says so (``unsupported``, ``unsure``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from .model import Plane
from .planes import snap

__all__ = ["SideCandidate", "side_candidates", "visible_share", "furniture_side", "furniture_box", "side_faces",
           "volume_edge_points", "SIDE_SUPPORT_SHARE", "MIN_VISIBLE_SHARE", "MIN_HEIGHT_SHARE", "EDGE_VOXELS"]

#: A plane can bound the room on its side when it has at least this share of the support of the
#: best plane on the same side (smaller ones are furniture sides or clutter); the axis-wide
#: share it replaces (0.25) stays, per side: on the family a windowed wall has 25 - 60 % of the
#: points of the opposite wall (seed 12: 415 against 1697), so the axis-wide share dropped it.
SIDE_SUPPORT_SHARE = 0.25
#: A candidate face is seen when at least this share of its points is visible from some capture
#: position (not behind a nearer plane of its side where that plane has points). On the family
#: (24 rooms, quick sizes; docs/spatial_family.md) every candidate within 10 cm of its true face
#: that was chosen is 1.00 visible; the layers of minima behind a surface that were rejected are
#: 0.00 - 0.32, and the three chosen at 0.5 that were wrong by 0.26 - 0.91 m were 0.57 - 0.75.
MIN_VISIBLE_SHARE = 0.9
#: Occupancy cell of a plane's points, in tolerances (as RANSAC's in-plane connectivity,
#: ``planes._COMPONENT_CELL_TOLERANCES``: points further apart are separate surfaces)...
OCCUPANCY_CELL_TOLERANCES = 4.0
#: ...dilated by this many cells (the gaps between depth-from-focus points on one surface).
OCCUPANCY_DILATE = 1
#: A nearer plane occludes a candidate only when it is at least this many tolerances in front of
#: it (within that they are one noisy surface), and only when it has at least the candidate's
#: support: the layers of depth-from-focus minima beside a surface come from that surface's own
#: rays and are weaker than it, in front of it (seed 9's wall: 92 and 140 points in front of
#: 269) as behind it (seed 12's ceiling: 544 and 453 behind 956).
OCCLUDER_GAP_TOLERANCES = 2.0
#: The room frame's up axis (:func:`.planes.manhattan_frame`: columns x, up, z).
UP_AXIS = 1
#: A wall candidate is a furniture side, not the room's face, when its points span less than
#: this share of the room's height (floor to ceiling: the side of a table or cabinet ends at its
#: top)...
MIN_HEIGHT_SHARE = 0.5
#: ...**and** the floor's and ceiling's points more than this many tolerances beyond it...
BEYOND_TOLERANCES = 3.0
#: ...number at least this share of its own support (a wall ends the floor and the ceiling where
#: it stands). From the family (docs/spatial_family.md, "Sure faces the probe images contradict",
#: sixth session, HC): at full size the wrong sure +X faces of seeds 16 and 20 (tables' sides
#: 3.9 and 3.7 m inside the wall, 382 and 795 points) span 0.38 and 0.33 of the height with 1.25
#: and 0.45 x their support of floor and ceiling points beyond them; over the 24 quick rooms the
#: chosen walls span 0.33 (seed 12's -Z wall, a window above its points) to 0.98 of the height
#: with at most 0.07 x their support beyond. So 0.2, between 0.07 and 0.45 (a factor 2 - 3 from
#: each); height alone would drop seed 12's right wall, so the pair is required.
BEYOND_SHARE = 0.2
#: A wall candidate of any height is not the room's face when the floor's and ceiling's points
#: beyond it number at least this share of its support. From the family (docs/spatial_family.md,
#: seventh session, HC): the right walls (within 0.3 m of the truth) have at most 0.072 x their
#: support beyond them (80 quick candidates, seeds 0-23: seed 17's +X wall) and 0.047 at full
#: size (59 candidates of 20 rooms' reports); the wall-high planes 0.35 - 0.53 m inside the true
#: +X walls that full-size seeds 1 and 19 chose have 0.135 and 0.158. So 0.1, between them (a
#: factor 1.4 from each: a narrow margin, said there). On by default (the lead's call, seventh
#: session): full-size seed 19's worst point 56.5 -> 18.1 %, seed 1's 19.4 -> 15.2 %; the older
#: test_geometry case whose full-height "cabinet front" the floor and ceiling run 1.4 m past was
#: the expected +X face now gets the true wall (2.96 m of 3.0, said unsure).
BEYOND_ALONE_SHARE_MEASURED = 0.1
BEYOND_ALONE_SHARE = BEYOND_ALONE_SHARE_MEASURED
#: The span of a candidate's points along the up axis: these percentiles (outliers left out).
HEIGHT_PERCENTILES = (2.0, 98.0)
#: A rejected furniture side's box (:func:`furniture_box`) is widened by this many tolerances on
#: each side (the depth-from-focus points' scatter about the furniture's true edges).
OCCLUDER_MARGIN_TOLERANCES = 2.0
#: At most this many viewpoints (probe positions) are used, evenly taken (27 in the family).
MAX_VIEWPOINTS = 32
#: At most this many points of a candidate are tested for visibility (evenly taken).
MAX_TESTED_POINTS = 3000
#: Depth-from-focus points within this many voxels of the focal volume's bounds are dropped: the
#: aperture is cut there and the variance's minimum sits at the edge, not on a surface (on the
#: family 5 - 12 % of the points; the planes at the grid's edge were seeds 5, 12 and 16's
#: "walls" and ceilings).
EDGE_VOXELS = 1.5


@dataclass
class SideCandidate:
    """A plane snapped to a room axis, on one side of the capture, with its occupancy."""

    axis: int
    side: int                      # 0: the min side, 1: the max side
    offset: float                  # room frame, median of the inliers
    support: int
    inliers: NDArray[np.int64]
    cell: float
    origin: NDArray[np.float64]    # (2,) of the occupancy grid, in the other two axes
    occupied: NDArray[np.bool_]    # (nu, nv)

    def occupied_at(self, uv: NDArray) -> NDArray[np.bool_]:
        """Whether the plane has points at in-plane coordinates ``uv`` ((N, 2), other axes)."""
        ij = np.floor((uv - self.origin) / self.cell).astype(np.int64)
        ok = np.all((ij >= 0) & (ij < np.array(self.occupied.shape)), axis=1)
        out = np.zeros(len(uv), bool)
        out[ok] = self.occupied[ij[ok, 0], ij[ok, 1]]
        return out


def _other(axis: int) -> list[int]:
    return [a for a in range(3) if a != axis]


def _candidate(q: NDArray, pl: Plane, axis: int, side: int, offset: float, tol: float) -> SideCandidate:
    from scipy import ndimage

    cell = OCCUPANCY_CELL_TOLERANCES * tol
    uv = q[pl.inliers][:, _other(axis)]
    origin = uv.min(axis=0) - (OCCUPANCY_DILATE + 1) * cell
    ij = np.floor((uv - origin) / cell).astype(np.int64)
    occ = np.zeros(ij.max(axis=0) + OCCUPANCY_DILATE + 2, bool)
    occ[ij[:, 0], ij[:, 1]] = True
    if OCCUPANCY_DILATE:
        occ = ndimage.binary_dilation(occ, structure=np.ones((3, 3)), iterations=OCCUPANCY_DILATE)
    return SideCandidate(axis, side, offset, len(pl.inliers), pl.inliers, cell, origin, occ)


def side_candidates(q: NDArray, planes: Sequence[Plane], r: NDArray, snap_deg: float, tol: float,
                    centre: NDArray, views: NDArray | None = None
                    ) -> tuple[dict[tuple[int, int], list[SideCandidate]], int]:
    """The planes snapped to each room axis, by side of ``centre`` (room frame), leaving out
    those that do not have every one of ``views`` (room frame) inside, by the tolerance; and
    how many planes no axis took."""
    views_lo = None if views is None else views.min(axis=0)
    views_hi = None if views is None else views.max(axis=0)
    out: dict[tuple[int, int], list[SideCandidate]] = {(a, s): [] for a in range(3) for s in (0, 1)}
    other = 0
    for pl in planes:
        sn = snap(pl.normal, r, snap_deg)
        if sn is None:
            other += 1
            continue
        axis = sn[0]
        off = float(np.median(q[pl.inliers, axis]))
        side = int(off > centre[axis])
        if views_lo is not None and (off < views_hi[axis] + tol if side else off > views_lo[axis] - tol):
            continue   # the capture positions are inside the room: a plane among them is no face of it
        out[(axis, side)].append(_candidate(q, pl, axis, side, off, tol))
    return out, other


def visible_share(q: NDArray, cand: SideCandidate, nearer: Sequence[SideCandidate], views: NDArray) -> float:
    """Share of the candidate's points that some viewpoint sees: the segment from it to the point
    crosses no nearer plane of the side where that plane has points."""
    idx = cand.inliers
    if len(idx) > MAX_TESTED_POINTS:
        idx = idx[np.linspace(0, len(idx) - 1, MAX_TESTED_POINTS).astype(np.int64)]
    p = q[idx]
    if not nearer:
        return 1.0
    seen = np.zeros(len(p), bool)
    a = cand.axis
    for v in views:
        blocked = np.zeros(len(p), bool)
        d = p - v
        for occ in nearer:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (occ.offset - v[a]) / d[:, a]
            between = np.isfinite(t) & (t > 0) & (t < 1)
            if not between.any():
                continue
            x = v + t[between, None] * d[between]
            hit = np.zeros(len(p), bool)
            hit[np.flatnonzero(between)] = occ.occupied_at(x[:, _other(occ.axis)])
            blocked |= hit
        seen |= ~blocked
        if seen.all():
            break
    return float(seen.mean())


def _choose(q: NDArray, cands: Sequence[SideCandidate], views: NDArray, centre: NDArray, tol: float,
            ends: Sequence[SideCandidate | None] = ()) -> tuple[SideCandidate | None, list[dict[str, Any]]]:
    """The outermost strong candidate of one side that the viewpoints see; what was tried.

    With the room's floor and ceiling (``ends``: the faces chosen on the up axis) a wall
    candidate the room's own surfaces contradict (:func:`furniture_side`) is skipped as a
    face; it still occludes what lies behind it."""
    if not cands:
        return None, []
    best = max(c.support for c in cands)
    dist = {id(c): abs(c.offset - centre[c.axis]) for c in cands}
    strong = sorted((c for c in cands if c.support >= SIDE_SUPPORT_SHARE * best), key=lambda c: -dist[id(c)])
    tried: list[dict[str, Any]] = []
    for c in strong:
        nearer = [o for o in cands if dist[id(o)] < dist[id(c)] - OCCLUDER_GAP_TOLERANCES * tol
                  and o.support >= c.support]
        vis = visible_share(q, c, nearer, views)
        rec: dict[str, Any] = {"offset": c.offset, "support": c.support, "visible": vis}
        tried.append(rec)
        if vis < MIN_VISIBLE_SHARE:
            continue
        if c.axis != UP_AXIS and any(e is not None for e in ends):
            why = furniture_side(q, c, ends, tol, rec)
            if why:
                rec["rejected"] = why
                if rec["height_share"] < MIN_HEIGHT_SHARE:   # furniture: its box hides the wall behind it
                    rec["occluder"] = furniture_box(q, c, tol)
                continue
        return c, tried
    return None, tried


def furniture_side(q: NDArray, cand: SideCandidate, ends: Sequence[SideCandidate | None], tol: float,
                   rec: dict[str, Any] | None = None) -> str:
    """Why a wall candidate is the side of a piece of furniture, not the room's wall ("" when it
    may be the wall): its points end low (they span under :data:`MIN_HEIGHT_SHARE` of the
    height between the floor and the ceiling, ``ends``) **and** the floor or the ceiling goes on
    beyond it (their points more than :data:`BEYOND_TOLERANCES` tolerances past it number at
    least :data:`BEYOND_SHARE` of its support). A wall reaches the ceiling, or ends the floor
    and the ceiling where it stands; a table's side does neither. ``rec`` gets the measures."""
    floor_ceiling = [e for e in ends if e is not None]
    y = q[cand.inliers, UP_AXIS]
    lo = ends[0].offset if ends[0] is not None else float(np.percentile(q[:, UP_AXIS], 0.5))
    hi = ends[1].offset if len(ends) > 1 and ends[1] is not None else float(np.percentile(q[:, UP_AXIS], 99.5))
    a, b = np.percentile(y, HEIGHT_PERCENTILES)
    share = float(max(0.0, min(b, hi) - max(a, lo)) / (hi - lo)) if hi > lo else 1.0
    sign = 1.0 if cand.side else -1.0
    beyond = sum(int(np.count_nonzero(sign * (q[e.inliers, cand.axis] - cand.offset) > BEYOND_TOLERANCES * tol))
                 for e in floor_ceiling)
    ratio = beyond / max(cand.support, 1)
    if rec is not None:
        rec.update(height_share=share, beyond_share=ratio)
    if share < MIN_HEIGHT_SHARE and ratio >= BEYOND_SHARE:
        return (f"its points span {share:.2f} of the room's height (< {MIN_HEIGHT_SHARE}) and the floor and ceiling "
                f"go on beyond it ({beyond} points, {ratio:.2f} of its support): a furniture side, not the wall")
    if ratio >= BEYOND_ALONE_SHARE:
        return (f"the floor and ceiling go on beyond it ({beyond} points, {ratio:.2f} of its support, >= "
                f"{BEYOND_ALONE_SHARE}): a surface inside the room, not the wall")
    return ""


def furniture_box(q: NDArray, cand: SideCandidate, tol: float) -> dict[str, list[float]]:
    """The room-frame box a rejected furniture side (:func:`furniture_side`) stands for: from its
    plane outward (away from the capture) to the room's end, down to the floor, and across its
    points' :data:`HEIGHT_PERCENTILES` span in the two other axes, widened by
    :data:`OCCLUDER_MARGIN_TOLERANCES` tolerances. The probe-image sweep leaves the views' rays
    that cross it out (:func:`.face_sweep.occluded`): they see the furniture, not the wall."""
    p = q[cand.inliers]
    lo = np.full(3, -np.inf)
    hi = np.full(3, np.inf)
    m = OCCLUDER_MARGIN_TOLERANCES * tol
    for a in _other(cand.axis):
        a0, a1 = np.percentile(p[:, a], HEIGHT_PERCENTILES)
        lo[a], hi[a] = a0 - m, a1 + m
    lo[UP_AXIS] = -np.inf   # a table or cabinet stands on the floor
    (lo if cand.side else hi)[cand.axis] = cand.offset - m if cand.side else cand.offset + m
    return {"lo": [float(x) if np.isfinite(x) else None for x in lo],
            "hi": [float(x) if np.isfinite(x) else None for x in hi]}


def side_faces(q: NDArray, planes: Sequence[Plane], r: NDArray, snap_deg: float, tol: float,
               views: NDArray | None) -> tuple[dict[tuple[int, int], SideCandidate | None], dict[str, Any]]:
    """The face plane chosen on each side of each axis (None: no plane the capture saw there)
    and the evidence: ``{"faces": {"xmin": {"tried": [...], "chosen": offset}}, "unsnapped": n}``.

    ``views`` are the capture positions in the room frame (default: the points' median).
    """
    views = np.median(q, axis=0)[None, :] if views is None or not len(views) else np.asarray(views, float)
    if len(views) > MAX_VIEWPOINTS:
        views = views[np.linspace(0, len(views) - 1, MAX_VIEWPOINTS).astype(np.int64)]
    centre = np.median(views, axis=0)
    cands, other = side_candidates(q, planes, r, snap_deg, tol, centre, views)
    chosen: dict[tuple[int, int], SideCandidate | None] = {}
    evidence: dict[str, Any] = {}
    for key in sorted(cands, key=lambda k: (k[0] != UP_AXIS, k)):   # the floor and the ceiling first
        ends = [chosen.get((UP_AXIS, s)) for s in (0, 1)] if key[0] != UP_AXIS else []
        c, tried = _choose(q, cands[key], views, centre, tol, ends)
        chosen[key] = c
        evidence[f"{'xyz'[key[0]]}{('min', 'max')[key[1]]}"] = {"tried": tried,
                                                               "chosen": None if c is None else c.offset}
    return chosen, {"faces": evidence, "unsnapped": other, "centre": centre.tolist()}


def volume_edge_points(points: NDArray, volume, voxels: float = EDGE_VOXELS) -> NDArray[np.bool_]:
    """Which (world) points lie within ``voxels`` voxels of the focal volume's bounds (or outside)."""
    g = volume.grid
    lo = np.asarray(g.bounds_min, float)
    hi = np.asarray(g.bounds_max, float)
    m = voxels * float(g.voxel_size)
    return np.any((points < lo + m) | (points > hi - m), axis=1)
