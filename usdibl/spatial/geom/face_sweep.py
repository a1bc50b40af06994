"""Room faces the focal volume does not reach: a plane sweep straight on the probe images.

The focal volume reaches out to where the bright rays meet (:mod:`usdibl.spatial.focal.reach`),
so a wall further out gets no depth-from-focus points: on the room family (docs/
spatial_family.md, "Room faces beyond the focal grid") 17 of the 19 room faces more than 30 cm
off were walls beyond the grid, and the test points outside the fitted room all failed. Each
capture position saw those walls all the same. This module finds such a face from the probe
images alone, independent of the grid and its memory budget:

1. :func:`probe_views`: every capture position's radiance samples binned by world direction
   into an equirectangular map of log luminance (one map per position; lat-long and mirror-ball
   probes alike, since the samples carry world directions);
2. :func:`sweep_face`: candidate planes of one side of one room axis, from the furthest point
   the fit supports out to the room-size limit; on each, a grid of points, each looked up in
   every position's map (bilinear, unseen texels left out); the score of a plane is the
   robust spread of log luminance across positions (squared deviations from each point's
   median, clipped, pooled over the points by their counts). A textured surface is where the
   views agree; in front of it or behind it they see different spots of its texture;
3. the face is *found* only at a clear minimum: lower than the sweep's highest score on both
   sides of it by :data:`MIN_CONTRAST` and not at an end of the sweep; otherwise the side keeps
   its fallback and stays unsure (a textureless wall has no minimum: it is never guessed).

References
----------
Collins, R. T. (1996). A space-sweep approach to true multi-image matching. CVPR, 358-363.

Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...capture.colour import luminance_weights
from ...errors import GeometryError
from ...probe.latlong import world_to_latlong

__all__ = ["ProbeViews", "probe_views", "sweep_face", "sweep_unsure_sides", "viewpoint_positions", "plane_score",
           "first_clear_minimum", "MIN_CONTRAST", "MAX_ROOM_M", "STEP_M", "START_BACK_M", "MIN_VIEWS",
           "SCORE_FLOOR", "agreeing_points", "SKIP_DISAGREEING_POINTS", "AGREE_MAX", "MIN_AGREEING_SHARE",
           "sweep_sure_walls", "SWEEP_SURE_WALLS", "SURE_MAX_OUT_M"]

log = logging.getLogger(__name__)

#: Width of a position's direction map is sqrt(2 N) for N samples (a lat-long probe's own width),
#: at most this (a finer map than the sweep's points need costs memory, not accuracy).
MAX_MAP_WIDTH = 512
#: Smallest map width (a map coarser than ~6 degrees a texel cannot place a wall).
MIN_MAP_WIDTH = 64
#: At most this many capture positions are compared (evenly chosen; the family's grids have 8 - 27).
MAX_VIEWS = 64
#: Positions closer than this (metres) are one view (frames of one probe position are merged).
SAME_POSITION_M = 0.01
#: Luminance below this many times the capture's median is clamped before the log (black sky,
#: masked pixels: their log would dominate the spread).
LUM_FLOOR_FRACTION = 1e-3
#: Samples darker than this many times the capture's median can be left out of the maps (a texel
#: with nothing else is then unseen): a window onto a dark night reads black from every position
#: at every candidate plane. Off (0: every sample kept), measured both ways: in the analytic room
#: of tests/spatial/test_face_sweep.py a 2.4 m^2 black pane in the +X wall pulls the minimum
#: 0.15 m in (contrast 1.50; 0.01 here: 0.04 m out, 2.48; no pane: 0.05 m out, 2.86), but on the
#: family the pane's edge is the wall's one sharp feature: seed 16's +X wall (night window, 15 %
#: of the wall) at 512 px is found 0.18 m in at contrast 1.27 with the dark samples and not at
#: all without them (1.06); at quick sizes 0.01 changed no face of the 13 rooms with unsure sides
#: (docs/spatial_family.md, fifth session, HC).
DARK_UNSEEN_FRACTION = 0.0
#: Whether the views are compared in log RGB (True) or log luminance (False). On the family's
#: hard sides (seeds 1, 4, 15, 16) RGB changed the contrasts by at most 0.08 and found the same
#: faces at twice the cost: luminance.
COLOUR = False
#: Farthest room face from the opposite one, metres: the family's rooms are at most 10 m across
#: (usdibl_samples.room_family), plus a metre of slack.
MAX_ROOM_M = 11.0
#: Candidate planes every this many metres (the family's minima are 0.3 - 1 m wide at quick
#: sizes)...
STEP_M = 0.1
#: ...the one chosen refined between its neighbours every this many metres, then by a parabola.
FINE_STEP_M = 0.02
#: The sweep starts this far inside the side's fallback (a plane the fit has but doubts can be
#: confirmed where it is).
START_BACK_M = 0.5
#: Where a side without a plane finds no clear minimum outward, it is swept again inward from
#: its extreme points (depth-from-focus outliers may lie far beyond the face: the test take's
#: ceiling ended at 4.55 m, the true one at 3.0) down to this far beyond the capture positions.
START_CLEAR_M = 0.3
#: Points on a candidate plane every this many metres in each in-plane axis...
POINT_SPACING_M = 0.2
#: ...at most this many per axis (576 points a plane: the pooled spread's noise is far below
#: the family's contrasts)...
MAX_POINTS_AXIS = 24
#: ...and this far inside the current box's other faces (corners meet the other surfaces).
INSET_M = 0.25
#: A point counts on a plane only when at least this many views see it (a spread of two values
#: is too noisy to pool).
MIN_VIEWS = 4
#: Deviations of log radiance from a point's median are clipped at this (ln units: a factor
#: e^0.7 ~ 2): a view occluded by furniture, a light or a window is one bad value, not the
#: plane's score. At 1.5 the windows dominated (family seed 16: a window 15 % of the +X wall
#: held its sweep at 0.37 everywhere); at 0.7 the walls' own texture shows.
CLIP_LOG = 0.7
#: A plane is scored only when at least this share of its points is seen by MIN_VIEWS views.
MIN_SEEN_SHARE = 0.2
#: The face is found at a clear minimum: the highest score before it and within RISE_M after it
#: are at least this many times the minimum (plus SCORE_FLOOR). On the family (seeds 0-23, quick
#: sizes, all 144 sides swept) the best contrast of a minimum more than 30 cm from the true face
#: was at most 1.13 (seed 4's zneg, 2 m off); the unsure sides' true minima 1.29 - 3.09
#: (docs/spatial_family.md, "Room faces beyond the focal grid"). A narrow margin: said there.
#: At the issue's full sizes (512 px lat-longs, 256 px mirror balls; seeds 1, 2, 4, 5, 9, 16, 19,
#: 20, 21, 23, every side swept on the quick fit's box) the unsure sides' true minima had 1.27 -
#: 3.11 (5 of 14 placed, all within 0.18 m) and their best wrong one 1.13 (seed 20's +X wall):
#: the same bar from both sizes (docs/spatial_family.md, fifth session, HC).
MIN_CONTRAST = 1.25
#: The contrast divides by the minimum plus this (ln^2 units: a spread of 0.07, 7 % in luminance):
#: beyond a smooth, weakly textured surface every plane scores ~0.001 and a ratio of two such
#: noises is no minimum. On the family (seeds 0-23, quick sizes, every side swept: 144) 0 gave
#: 3 wrong minima on right faces with contrasts up to 1.83; 0.005 none (docs/spatial_family.md).
SCORE_FLOOR = 0.005
#: A minimum is local within this many metres on either side...
LOCAL_M = 0.3
#: ...and its rise is measured within this many metres beyond it (a surface is the first
#: agreement outward; further out a periodic texture may agree again).
RISE_M = 1.0
#: A face moved by the sweep may lie at most this close (metres) to the sweep's ends: a minimum
#: at an end is the sweep's range, not a surface.
END_MARGIN_M = 0.12
#: Whether a side's sweep leaves out the views' rays that cross the furniture the point fit
#: rejected as a wall (:func:`furniture_occluders`): the furniture's own edges and texture, seen
#: in front of the wall by some views and not by others, score against the wall's faint gradient.
SWEEP_SKIPS_FURNITURE = True
#: Whether a side's sweep leaves out the points of its planes that the views agree on at no
#: offset of the sweep (:data:`AGREE_MAX`): there the views see no surface of that side at any
#: depth (a window onto a night or a view, whose far field is by direction; the mixed pixels at
#: its edges; furniture or a lamp in front of the wall from some views), and those points' spread
#: (clipped at :data:`CLIP_LOG`, the largest of any point's) was most of the pooled score, so
#: the minimum was where *they* scored least. Full-size seed 16's +X wall (a night window 15 %
#: of it, a cabinet below it; docs/spatial_family.md, ninth session, H2): the points within the
#: window's outline scored 0.21 - 0.33 at every offset and pulled the first clear minimum to
#: 3.66 m (true 4.11; contrast 1.42); with them out (62 % of the points kept) 4.16 m, contrast
#: 3.6. A wall the views agree on everywhere (textureless or textured, seen right) keeps every
#: point: no change. **Off: a net loss on the family** (whole rooms at full size, ninth session):
#: seed 16's +X -0.40 -> -0.01 m (worst point 54.6 -> 12.5 %), but seed 20's +X sweep 3.78 -> 3.15 m
#: (true 3.80: -0.02 -> -0.65 m; worst point 16.5 -> 71.9 %, three points outside the fitted room)
#: and seed 4's -Z sweep -0.003 -> -0.062 m (fit only); in tests/spatial/test_face_sweep.py's
#: dark pane 0.15 m in -> 0.04 m out.
SKIP_DISAGREEING_POINTS = False
#: Whether the walls the point fit is sure of are swept as well and moved *out* to the sweep's
#: clear minimum when it lies more than 2 tolerances and at most :data:`SURE_MAX_OUT_M` beyond the
#: plane (:func:`sweep_sure_walls`). A wall whose surface is partly an opening (a window onto a
#: view or a night) gets depth-from-focus points biased into the room: the voxels at and behind
#: the wall near the window collect the rays through it, whose spread is high, so the rays'
#: minima fall in front. Issue 15's takes at 128 px: the +X (window) wall's points spread 0.6 m
#: with their mode 0.35 m inside (take 0; the -X wall's 0.05 m), its plane 0.21 m inside, while
#: the probe images' sweep (the window's points left out) has its minimum 0.09 m from the wall.
#: Only outward: the bias is inward, and a nearer surface that the views agree on is furniture.
#: **Off**: with :data:`SKIP_DISAGREEING_POINTS` on, takes 0 and 3 at 128 px had their +X insets cut
#: 0.215 -> 0.092 m and 0.317 -> 0.075 m (walls 12.4 -> 11.0 % and 13.4 -> 9.2 % per ray; take 3's
#: worst (a) 16.4 -> 11.8 %; take 0's ratio where lights change 0.23 -> 0.45, its target lost) and
#: no full-size wall moved (seeds 4, 13, 16, 20: every sure wall confirmed or kept); without it take
#: 0's sweep minimum is 0.06 m out (confirmed, no move): alone it was not measured to gain.
SWEEP_SURE_WALLS = False
#: The farthest a sure wall is moved out by the sweep (m): a layer of biased points, not a
#: different surface (takes at 128 px: 0.21 - 0.31 m inside).
SURE_MAX_OUT_M = 0.5
#: A point of the sweep's planes agrees at an offset where its spread (mean clipped squared
#: deviation of log luminance from its median, per view) is at most this (ln^2: a spread of
#: 0.14, 15 % in luminance). Seed 16's +X wall: its wall points 0.0006 - 0.005 at their best,
#: the window's 0.2 - 0.33 at theirs; 0.01 - 0.05 put the face at 4.06 - 4.16 m (true 4.11),
#: 0.1 at 3.66 (as with every point): 0.02, 4 x the score floor and 2.5 x from where it fails.
AGREE_MAX = 0.02
#: The disagreeing points are left out only when at least this share of the seen points agree
#: somewhere (fewer: the side's sweep is scored as before, every point in).
MIN_AGREEING_SHARE = 0.2


@dataclass(frozen=True)
class ProbeViews:
    """Each capture position's log radiance by world direction (equirectangular, NaN unseen)."""

    positions: NDArray[np.float64]     # (V, 3) world
    log_lum: NDArray[np.float32]       # (V, H, W, C): C = 1 (log luminance) or 3 (log RGB)

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    @property
    def width(self) -> int:
        return int(self.log_lum.shape[2])


def probe_views(origins: ArrayLike, dirs: ArrayLike, radiance: ArrayLike, frame: ArrayLike, *,
                working_space: str | None = None, width: int | None = None,
                frame_positions: ArrayLike | None = None) -> ProbeViews:
    """The direction maps of a capture's radiance samples, one per capture position.

    Parameters
    ----------
    origins, dirs : (N, 3) array_like
        World origins and directions of the samples.
    radiance : (N, 3) array_like
        RGB radiance (working space).
    frame : (N,) array_like
        Frame index of each sample; frames at one position (within :data:`SAME_POSITION_M`)
        are one view.
    width : int, optional
        Map width (height = width / 2); default from the samples per view.
    frame_positions : (F, 3) array_like, optional
        Each frame's capture position (indexed by ``frame``); default the mean origin of its
        samples (a mirror ball's reflection points lie within its radius of the centre).

    Raises
    ------
    GeometryError
        No valid sample.
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    w = luminance_weights(working_space) if working_space else luminance_weights()
    y = np.asarray(radiance, dtype=np.float64).reshape(-1, 3) @ np.asarray(w, dtype=np.float64)
    f = np.asarray(frame).reshape(-1)
    ok = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1) & np.isfinite(y) & (y >= 0)
    if not ok.any():
        raise GeometryError("probe views: no valid radiance sample")
    o, d, y, f = o[ok], d[ok], y[ok], f[ok]
    frames, finv = np.unique(f, return_inverse=True)
    if frame_positions is not None:
        centres = np.asarray(frame_positions, dtype=np.float64).reshape(-1, 3)[frames.astype(np.int64)]
    else:
        centres = np.stack([o[finv == k].mean(axis=0) for k in range(len(frames))])
    _, vinv = np.unique(np.round(centres / SAME_POSITION_M).astype(np.int64), axis=0, return_inverse=True)
    view = vinv.reshape(-1)[finv]
    nv = int(view.max()) + 1
    pos = np.stack([centres[vinv.reshape(-1) == k].mean(axis=0) for k in range(nv)])
    if nv > MAX_VIEWS:   # a moving probe: evenly chosen positions (the memory of the maps)
        keep = np.unique(np.linspace(0, nv - 1, MAX_VIEWS).astype(np.int64))
        remap = np.full(nv, -1, np.int64)
        remap[keep] = np.arange(len(keep))
        sel = remap[view] >= 0
        o, d, y, f, view, ok = o[sel], d[sel], y[sel], f[sel], remap[view][sel], np.flatnonzero(ok)[sel]
        pos, nv = pos[keep], len(keep)
    if width is None:
        per_view = len(y) / nv
        width = int(np.clip(2 * round(math.sqrt(2.0 * per_view) / 2), MIN_MAP_WIDTH, MAX_MAP_WIDTH))
    h = width // 2
    u, v = world_to_latlong(d)
    col = np.clip((u * width).astype(np.int64), 0, width - 1)
    row = np.clip((v * h).astype(np.int64), 0, h - 1)
    med = max(float(np.median(y)), 1e-30)
    rgb = np.asarray(radiance, dtype=np.float64).reshape(-1, 3)[ok]
    lg = np.log(np.maximum(rgb if COLOUR else y[:, None], LUM_FLOOR_FRACTION * med))
    lit = (y >= DARK_UNSEEN_FRACTION * med).astype(np.float64)
    key = (view * h + row) * width + col
    c = np.bincount(key, weights=lit, minlength=nv * h * width)
    maps = np.empty((nv, h, width, lg.shape[1]), np.float32)
    for ch in range(lg.shape[1]):
        sm = np.bincount(key, weights=lg[:, ch] * lit, minlength=nv * h * width)
        with np.errstate(invalid="ignore", divide="ignore"):
            maps[..., ch] = np.where(c > 0, sm / np.maximum(c, 1), np.nan).reshape(nv, h, width)
    return ProbeViews(pos, maps)


def _lookup(views: ProbeViews, pts: NDArray) -> NDArray[np.float64]:
    """Log luminance (V, P) each view sees towards world points ``pts`` (P, 3); NaN unseen.
    Bilinear over the map's texels, unseen texels left out (the others renormalised)."""
    nv, h, w, nc = views.log_lum.shape
    u, v = world_to_latlong(pts[None, :, :] - views.positions[:, None, :])
    x = u * w - 0.5
    yy = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.minimum(np.floor(yy).astype(np.int64), h - 1)
    fx, fy = (x - x0)[..., None], (yy - y0)[..., None]
    k = np.arange(nv)[:, None]
    acc = np.zeros(x.shape + (nc,))
    wsum = np.zeros(x.shape + (nc,))
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        r = np.minimum(y0 + dy, h - 1)
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            val = views.log_lum[k, r, np.mod(x0 + dx, w)].astype(np.float64)
            ok = np.isfinite(val)
            wt = wy * wx * ok
            acc += np.where(ok, val, 0.0) * wt
            wsum += wt
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum > 1e-6, acc / np.maximum(wsum, 1e-12), np.nan)


def _plane_points(lo: NDArray, hi: NDArray, axis: int) -> NDArray[np.float64]:
    """(P, 3) room-frame points on the face of ``axis`` (its coordinate left 0), inset."""
    other = [a for a in range(3) if a != axis]
    grids = []
    for a in other:
        a0, a1 = lo[a] + INSET_M, hi[a] - INSET_M
        if a1 <= a0:
            a0 = a1 = 0.5 * (lo[a] + hi[a])
        n = int(np.clip(math.ceil((a1 - a0) / POINT_SPACING_M) + 1, 2, MAX_POINTS_AXIS))
        grids.append(np.linspace(a0, a1, n))
    gu, gv = np.meshgrid(*grids, indexing="ij")
    pts = np.zeros((gu.size, 3))
    pts[:, other[0]] = gu.ravel()
    pts[:, other[1]] = gv.ravel()
    return pts


def occluded(views_room: NDArray, pts_room: NDArray, boxes: Sequence[Mapping[str, Any]]) -> NDArray[np.bool_]:
    """(V, P): whether the segment from each view to each point (room frame) crosses one of
    ``boxes`` (``{"lo": [3], "hi": [3]}``, None unbounded: :func:`.room_faces.furniture_box`)."""
    out = np.zeros((len(views_room), len(pts_room)), bool)
    v = np.asarray(views_room, dtype=np.float64)[:, None, :]
    d = np.asarray(pts_room, dtype=np.float64)[None, :, :] - v
    for b in boxes:
        lo = np.array([-np.inf if x is None else x for x in b["lo"]], float)
        hi = np.array([np.inf if x is None else x for x in b["hi"]], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - v) / d, (hi - v) / d
        near = np.where(d == 0, np.where((v >= lo) & (v <= hi), -np.inf, np.inf), np.minimum(t1, t2))
        far = np.where(d == 0, np.where((v >= lo) & (v <= hi), np.inf, -np.inf), np.maximum(t1, t2))
        t0, t1_ = np.nanmax(near, axis=2), np.nanmin(far, axis=2)
        out |= (t1_ >= np.maximum(t0, 0.0)) & (t0 <= 1.0)
    return out


def _point_spreads(views: ProbeViews, world: NDArray, hidden: NDArray | None = None
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64], int]:
    """Per point of ``world`` (P, 3): the sum over the views and channels of the clipped squared
    deviations of log radiance from the point's median, how many views see it, and the channel
    count. ``hidden`` (V, P): view-point pairs left out (the rays cross furniture, :func:`occluded`)."""
    vals = _lookup(views, world)                       # (V, P, C)
    if hidden is not None:
        vals[hidden] = np.nan
    seen = np.isfinite(vals).all(axis=2)
    n = seen.sum(axis=0)
    dev = np.zeros(len(n))
    good = n >= MIN_VIEWS
    if good.any():
        v = vals[:, good]
        with np.errstate(all="ignore"):
            med = np.nanmedian(v, axis=0)
        dev[good] = np.where(seen[:, good, None], np.minimum((v - med) ** 2, CLIP_LOG ** 2), 0.0).sum(axis=(0, 2))
    return dev, n, int(vals.shape[2])


def _pooled(dev: NDArray, n: NDArray, nc: int, keep: NDArray | None = None) -> tuple[float, float]:
    """The pooled spread of the points seen by :data:`MIN_VIEWS` views (and in ``keep``) and the
    share of points so seen."""
    good = n >= MIN_VIEWS
    if not good.any():
        return float("inf"), 0.0
    use = good if keep is None else good & keep
    if not use.any():
        return float("inf"), float(good.mean())
    return float(dev[use].sum() / max(float((n[use] - 1).sum()) * nc, 1.0)), float(good.mean())


def plane_score(views: ProbeViews, world: NDArray, hidden: NDArray | None = None) -> tuple[float, float]:
    """Robust spread of log radiance across the views at world points (P, 3): the pooled mean
    of clipped squared deviations from each point's median (per channel); and the share of
    points seen by :data:`MIN_VIEWS` views or more. ``hidden`` (V, P): view-point pairs left out
    (the rays cross furniture, :func:`occluded`)."""
    return _pooled(*_point_spreads(views, world, hidden))


def agreeing_points(dev: NDArray, n: NDArray, nc: int) -> NDArray[np.bool_] | None:
    """Which points of a sweep's planes (``dev``, ``n``: (O, P) per offset, :func:`_point_spreads`)
    the views agree on at some offset (spread at most :data:`AGREE_MAX`); None when fewer than
    :data:`MIN_AGREEING_SHARE` of the points seen agree anywhere (then every point is scored)."""
    good = n >= MIN_VIEWS
    with np.errstate(all="ignore"):
        spread = np.where(good, dev / np.maximum((n - 1) * nc, 1), np.inf)
    ever = good.any(axis=0)
    keep = spread.min(axis=0) <= AGREE_MAX
    if not ever.any() or keep[ever].mean() < MIN_AGREEING_SHARE:
        return None
    return keep


def sweep_face(views: ProbeViews, r: NDArray, lo: NDArray, hi: NDArray, axis: int, side: int,
               start: float, stop: float, *, step: float = STEP_M,
               occluders: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """Sweep the face of one side of a room axis from ``start`` to ``stop`` (room-frame offsets).

    Parameters
    ----------
    views : ProbeViews
        The capture's direction maps (:func:`probe_views`).
    r : (3, 3) array_like
        world_from_room.
    lo, hi : (3,) array_like
        The current room box (room frame): the candidate planes span its other two axes.
    axis, side : int
        The room axis and side (0: min, 1: max) swept.
    start, stop : float
        The sweep's range along the axis, room frame (``start`` nearer the capture).
    occluders : sequence of mapping
        Room-frame boxes (furniture the point fit rejected as a wall, :func:`.room_faces.furniture_box`):
        a view's ray to a point that crosses one is left out of that point's spread.

    Returns
    -------
    dict
        ``found`` (bool), ``offset`` (the minimum, refined; NaN when not found), ``contrast``
        (the lesser of the two sides' highest score over the minimum), ``score``,
        ``offsets``/``scores`` (the curve), ``seen`` (share of points seen at the minimum) and
        ``why`` (a sentence when not found).
    """
    r = np.asarray(r, dtype=np.float64)
    base = _plane_points(np.asarray(lo, float), np.asarray(hi, float), axis)
    offs = np.linspace(start, stop, max(int(math.floor(abs(stop - start) / step)) + 1, 2))
    scores, seen, (dev, n, nc) = _curve(views, r, base, axis, offs, occluders)
    keep = agreeing_points(dev, n, nc) if SKIP_DISAGREEING_POINTS else None
    if keep is not None:
        scores = _rescored(dev, n, nc, seen, keep)
    rec: dict[str, Any] = {"found": False, "offset": float("nan"), "contrast": float("nan"),
                           "score": float("nan"), "start": float(start), "stop": float(stop),
                           "offsets": offs.round(4).tolist(),
                           "scores": [float(x) if np.isfinite(x) else None for x in scores],
                           "agreeing_share": 1.0 if keep is None else float(keep[(n >= MIN_VIEWS).any(axis=0)].mean())}
    if np.isfinite(scores).sum() < 3:
        rec["why"] = "the views see too little of the candidate planes"
        return rec
    k, contrast = first_clear_minimum(offs, scores)
    # the minimum to FINE_STEP_M between its neighbours, then a parabola through the finest three
    fine = np.linspace(offs[max(k - 1, 0)], offs[min(k + 1, len(offs) - 1)], 2 * int(round(step / FINE_STEP_M)) + 1)
    fs_, _, _ = _curve(views, r, base, axis, fine, occluders, keep)
    j = int(np.argmin(fs_))
    off = float(fine[j])
    if 0 < j < len(fine) - 1 and np.all(np.isfinite(fs_[j - 1:j + 2])):
        a, b, c = fs_[j - 1], fs_[j], fs_[j + 1]
        if a - 2 * b + c > 0:
            off += float(np.clip(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5)) * (fine[1] - fine[0])
    rec.update(contrast=float(contrast), score=float(scores[k]), seen=float(seen[k]), minimum=off)
    if contrast < MIN_CONTRAST:
        rec["why"] = (f"no clear minimum of the views' spread (best contrast {contrast:.2f} < {MIN_CONTRAST}, at "
                      f"{off:.2f} m): the surface there may be textureless or hidden")
    else:
        rec.update(found=True, offset=off)
    return rec


def _curve(views: ProbeViews, r: NDArray, base: NDArray, axis: int, offs: NDArray,
           occluders: Sequence[Mapping[str, Any]] = (), keep: NDArray | None = None
           ) -> tuple[NDArray, NDArray, tuple[NDArray, NDArray, int]]:
    """Scores (inf where too little is seen) and seen shares of the planes at ``offs``, the
    views' rays through ``occluders`` (room-frame boxes) left out and only the points in ``keep``
    scored; and the per-point spreads ((O, P) sums, view counts, channels: :func:`_point_spreads`)."""
    scores = np.full(len(offs), np.inf)
    seen = np.zeros(len(offs))
    vr = views.positions @ r
    devs, counts, nc = [], [], 1
    for i, c in enumerate(offs):
        pts = base.copy()
        pts[:, axis] = c
        dev, n, nc = _point_spreads(views, pts @ r.T, occluded(vr, pts, occluders) if occluders else None)
        devs.append(dev)
        counts.append(n)
        sc, sh = _pooled(dev, n, nc, keep)
        if sh >= MIN_SEEN_SHARE:
            scores[i], seen[i] = sc, sh
    return scores, seen, (np.asarray(devs), np.asarray(counts), nc)


def _rescored(dev: NDArray, n: NDArray, nc: int, seen: NDArray, keep: NDArray) -> NDArray:
    """A curve's scores with only the points in ``keep`` (the offsets too little seen stay inf)."""
    out = np.full(len(dev), np.inf)
    for i in range(len(dev)):
        if seen[i] >= MIN_SEEN_SHARE:
            out[i] = _pooled(dev[i], n[i], nc, keep)[0]
    return out


def first_clear_minimum(offs: NDArray, scores: NDArray) -> tuple[int, float]:
    """The first clear minimum of a sweep, outward from its start: a local minimum (within
    :data:`LOCAL_M`) away from the ends (:data:`END_MARGIN_M`) whose score plus
    :data:`SCORE_FLOOR` is :data:`MIN_CONTRAST` times below both the highest score before it and
    the highest within :data:`RISE_M` after it. The first surface the views agree on is the
    face: a periodic texture repeats its agreement further out (the family's checker floors at
    their period). Returns its index and contrast, or (where none is clear) the index of the
    best contrast and that contrast."""
    s = np.where(np.isfinite(scores), scores, np.inf)
    n = len(s)
    step = abs(float(offs[1] - offs[0])) if n > 1 else 1.0
    lw, rw = max(1, int(round(LOCAL_M / step))), max(1, int(round(RISE_M / step)))
    best, best_c = int(np.argmin(s)), 0.0
    for k in range(1, n - 1):
        if not np.isfinite(s[k]) or s[k] > s[max(0, k - lw):k + lw + 1].min():
            continue
        if min(abs(offs[k] - offs[0]), abs(offs[k] - offs[-1])) < END_MARGIN_M:
            continue
        left, right = s[:k][np.isfinite(s[:k])], s[k + 1:k + 1 + rw][np.isfinite(s[k + 1:k + 1 + rw])]
        if not len(left) or not len(right):
            continue
        c = float(min(left.max(), right.max()) / (s[k] + SCORE_FLOOR))
        if c >= MIN_CONTRAST:
            return k, c
        if c > best_c:
            best, best_c = k, c
    return best, best_c


def _side_range(lo: NDArray, hi: NDArray, axis: int, side: int, centre: NDArray) -> tuple[float, float]:
    """Where one side's sweep runs: from :data:`START_BACK_M` inside its current face out to the
    room-size limit (:data:`MAX_ROOM_M` from the opposite face, at most the focal reach's cap
    from the capture's centre)."""
    from ..focal.reach import REACH_CAP_M

    if side:
        return float(hi[axis] - START_BACK_M), float(min(lo[axis] + MAX_ROOM_M, centre[axis] + REACH_CAP_M))
    return float(lo[axis] + START_BACK_M), float(max(hi[axis] - MAX_ROOM_M, centre[axis] - REACH_CAP_M))


def _summary(res: dict[str, Any]) -> dict[str, Any]:
    return {k: res[k] for k in ("found", "offset", "minimum", "contrast", "score", "start", "stop", "why", "inner_pass",
                                "agreeing_share")
            if k in res}


def furniture_occluders(room_stats: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The boxes of the wall candidates the point fit rejected as furniture sides
    (``face_evidence[side]["tried"][k]["occluder"]``, :func:`.room_faces.furniture_box`)."""
    return [t["occluder"] for ev in room_stats.get("face_evidence", {}).values() for t in ev.get("tried", [])
            if t.get("occluder")]


def sweep_unsure_sides(views: ProbeViews, r: NDArray, lo: NDArray, hi: NDArray, room_stats: dict[str, Any],
                       centre: NDArray, tol: float) -> dict[str, dict[str, Any]]:
    """Sweep every room side the point fit is unsure of on the probe images; move it where the
    views agree (``lo``, ``hi`` and ``room_stats`` updated in place).

    A side without a plane (``unsupported``) takes the sweep's clear minimum; a doubted plane
    (the focal volume ended beyond it) is confirmed when the minimum is within 2 ``tol`` of it
    and moved to the minimum otherwise (the sweep starts :data:`START_BACK_M` inside the
    side); a side without a plane that finds nothing outward is swept again inward, from its
    extreme points to :data:`START_CLEAR_M` beyond the capture positions (outliers may end the
    points beyond the face). Either way the side is no longer unsure; a side without a clear
    minimum keeps its fallback and its unsure sentence, with the sweep's reason added.

    Returns
    -------
    dict
        Per side name (``"xmax"``): the sweep's summary and ``"action"`` (``moved``,
        ``confirmed``, ``kept``).
    """
    out: dict[str, dict[str, Any]] = {}
    unsure = list(room_stats.get("unsure", []))
    occ = furniture_occluders(room_stats) if SWEEP_SKIPS_FURNITURE else []
    for name in sorted({u.split(":")[0] for u in unsure}):
        axis, side = "xyz".index(name[0]), int(name[1:] == "max")
        start, stop = _side_range(lo, hi, axis, side, centre)
        res = sweep_face(views, r, lo, hi, axis, side, start, stop, occluders=occ)
        cur = float(hi[axis] if side else lo[axis])
        plane = name not in room_stats.get("unsupported", [])
        if not res["found"] and not plane:   # the extreme points may be outliers beyond the face
            q = views.positions @ np.asarray(r, dtype=np.float64)
            inner = float(q[:, axis].max() + START_CLEAR_M if side else q[:, axis].min() - START_CLEAR_M)
            if (cur - inner) * (1 if side else -1) > 2 * START_BACK_M:
                res2 = sweep_face(views, r, lo, hi, axis, side, inner, cur, occluders=occ)
                if res2["found"]:
                    res = dict(res2, inner_pass=True)
        outward = (res["offset"] - cur) * (1 if side else -1) if res["found"] else float("nan")
        rec = _summary(res)
        if not res["found"]:
            rec["action"] = "kept"
        elif plane and abs(outward) <= 2 * tol:
            rec["action"] = "confirmed"
        else:   # the doubted plane or the extreme points give way to where the views agree
            rec["action"] = "moved"
            rec["moved_m"] = float(outward)
            (hi if side else lo)[axis] = res["offset"]
        out[name] = rec
        if rec["action"] == "kept":
            unsure = [u + f"; the probe-image sweep: {rec['why']}" if u.split(":")[0] == name else u for u in unsure]
        else:
            unsure = [u for u in unsure if u.split(":")[0] != name]
            room_stats["unsupported"] = [s for s in room_stats.get("unsupported", []) if s != name]
            log.info("room side %s %s by the probe-image sweep at %.2f m (contrast %.2f)", name, rec["action"],
                     res["offset"], res["contrast"])
    room_stats["unsure"] = unsure
    room_stats["beyond_grid"] = out
    return out


def sweep_sure_walls(views: ProbeViews, r: NDArray, lo: NDArray, hi: NDArray, room_stats: dict[str, Any],
                     tol: float, up_axis: int = 1) -> dict[str, dict[str, Any]]:
    """Sweep each wall side the point fit chose a plane for (not unsure, not the floor or the
    ceiling: ``up_axis``) on the probe images from :data:`START_BACK_M` inside it to
    :data:`SURE_MAX_OUT_M` plus :data:`RISE_M` beyond; move it out to the sweep's clear minimum
    when that lies more than 2 ``tol`` and at most :data:`SURE_MAX_OUT_M` beyond the plane
    (``lo``, ``hi`` updated in place). Returns (and records as ``room_stats["sure_walls"]``) per
    side the sweep's summary and ``action`` (``moved``, ``confirmed``, ``kept``)."""
    out: dict[str, dict[str, Any]] = {}
    skip = {u.split(":")[0] for u in room_stats.get("unsure", [])} | set(room_stats.get("unsupported", []))
    skip |= set(room_stats.get("beyond_grid", {}))
    occ = furniture_occluders(room_stats) if SWEEP_SKIPS_FURNITURE else []
    for axis in range(3):
        if axis == up_axis:
            continue
        for side in (0, 1):
            name = f"{'xyz'[axis]}{('min', 'max')[side]}"
            if name in skip:
                continue
            sign = 1.0 if side else -1.0
            cur = float(hi[axis] if side else lo[axis])
            start, stop = cur - sign * START_BACK_M, cur + sign * (SURE_MAX_OUT_M + RISE_M)
            res = sweep_face(views, r, lo, hi, axis, side, start, stop, occluders=occ)
            rec = _summary(res)
            outward = (res["offset"] - cur) * sign if res["found"] else float("nan")
            if res["found"] and 2 * tol < outward <= SURE_MAX_OUT_M:
                rec.update(action="moved", moved_m=float(outward))
                (hi if side else lo)[axis] = res["offset"]
                log.info("room side %s moved out %.2f m by the probe-image sweep (contrast %.2f)", name, outward,
                         res["contrast"])
            else:
                rec["action"] = "confirmed" if res["found"] and abs(outward) <= 2 * tol else "kept"
            out[name] = rec
    room_stats["sure_walls"] = out
    return out


def viewpoint_positions(viewpoints: ArrayLike | ProbeViews | None) -> NDArray[np.float64] | None:
    """The (V, 3) world capture positions of ``viewpoints`` (an array or :class:`ProbeViews`)."""
    if viewpoints is None:
        return None
    if isinstance(viewpoints, ProbeViews):
        return viewpoints.positions
    return np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
