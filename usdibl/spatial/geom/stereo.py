"""Furniture surfaces from the probe images: plane-sweep stereo with an occlusion-robust score.

Depth from focus (:mod:`.depth_from_focus`) finds a surface where *every* sample ray through a
voxel agrees. A box's top is seen from the probes above it, its sides from the probes beside and
below it: each voxel there is crossed by both, so the focal volume's variance is at its maximum
on a cabinet's top and the family's boxes got 0 - 30 points where the walls' density would give
130 - 370 (docs/spatial_family.md, "Furniture: carving and clusters"). The probe images hold the
answer: each position's view (:func:`.face_sweep.probe_views`) is compared point by point.

For each capture position (the *reference*) and each of :data:`DIRECTIONS` directions:

1. the ray's point on the fitted room box is scored first; a ray the room explains (the
   reference and at least :data:`K_BEST` other views agree there) is not swept;
2. the rest are swept in depth (:data:`DEPTH_STEPS` depths, geometric, from :data:`T_MIN_M` to
   :data:`FRONT_MARGIN_TOL` tolerances in front of the room face); at each depth the point is
   looked up in every other view that sees it from an angle of at least
   :data:`MIN_PARALLAX_DEG` (a view along the same ray agrees at every depth), and the score is
   the mean of the best-agreeing :data:`BEST_SHARE` (at least :data:`K_BEST`) of the clipped
   squared log-luminance differences to the reference (the views an object hides disagree but
   do not veto; Kang, Szeliski and Chai 2001);
3. a surface point is the depth of the lowest score where it is a clear minimum: at most
   :data:`MAX_SCORE`, and :data:`MIN_CONTRAST` times below both the ray's median score and the
   room face's;
4. a point is kept only where points found from :data:`MIN_OTHER_REFS` other positions lie
   near it (:func:`confirmed_points`).

Rays at or next to a light (:data:`MAX_BRIGHTNESS`, :data:`BRIGHT_MARGIN_TEXELS`) are not swept.

References
----------
Collins, R. T. (1996). A space-sweep approach to true multi-image matching. CVPR, 358-363.

Kang, S. B., Szeliski, R., Chai, J. (2001). Handling occlusions in dense multi-view stereo.
CVPR, I-103 - I-110.
"""
from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...probe.latlong import world_to_latlong

__all__ = ["sight_depths", "stereo_points", "with_stereo_points", "sweep_rays", "fibonacci_directions", "confirmed_points",
           "DIRECTIONS", "K_BEST", "BEST_SHARE", "MAX_SCORE", "MIN_CONTRAST", "MIN_PARALLAX_DEG", "STEREO"]

log = logging.getLogger(__name__)

#: Directions swept per capture position (a Fibonacci sphere: ~4.5 degrees apart, about a texel
#: and a half of the quick captures' 128-wide maps).
DIRECTIONS = 2048
#: Depths per ray, geometric from T_MIN_M to the room face (steps of ~7 % of the depth: a
#: texel's parallax at the family's 0.5 - 1.5 m probe spacing and 1 - 5 m distances).
DEPTH_STEPS = 48
#: Nearest depth swept, metres (the probe's own neighbourhood).
T_MIN_M = 0.3
#: A surface point lies at least this many fit tolerances in front of the room face (nearer the
#: face it is the room's).
FRONT_MARGIN_TOL = 3.0
#: Views seeing a point within this angle of the reference ray are not compared (they agree at
#: every depth).
MIN_PARALLAX_DEG = 6.0
#: The score pools the best-agreeing BEST_SHARE of the views that see the point, at least
#: K_BEST of them (fewer seen: no score).
K_BEST = 3
BEST_SHARE = 0.4
#: Squared log-luminance differences are clipped at this (ln units, as face_sweep.CLIP_LOG).
CLIP_LOG = 0.7
#: A ray brighter than this many times the maps' median is a light or a window, not furniture
#: (the family's lights are 20 - 10^4 times the walls; its brightest furniture top ~6 times).
MAX_BRIGHTNESS = 12.0
#: ...and so is a ray within this many texels of such a one (a light's edge blends it with the
#: ceiling in the bilinear lookups: on the family's seed 1 the stereo points next to its ceiling
#: lights grew the ceiling halo's box from 1.2 to 4.0 m^3 of false volume).
BRIGHT_MARGIN_TEXELS = 2
#: A ray the room face explains (score at most this) is not swept.
ROOM_EXPLAINED = 0.01
#: A point's score is at most this (ln^2: a 15 % spread)...
MAX_SCORE = 0.02
#: ...and this many times below the ray's median score and the room face's score.
MIN_CONTRAST = 3.0
#: The contrast divides by the score plus this (ln^2), as face_sweep.SCORE_FLOOR.
SCORE_FLOOR = 0.002
#: A point is kept only when points found from at least MIN_OTHER_REFS other capture positions
#: lie within CONFIRM_TOL fit tolerances of it: chance agreements along one ray are scattered,
#: a surface is found from several positions. On family seed 0 (quick sizes; 1161 raw points)
#: 0.1 m and 2 positions kept 221 of 344 points on the table and cabinet and 42 of 817 elsewhere
#: (docs/spatial_family.md, "Furniture surfaces from the probe images").
CONFIRM_TOL = 1.7
MIN_OTHER_REFS = 2
#: Whether :func:`fit_geometry <.fit.fit_geometry>` adds the stereo points to its furniture
#: candidates when it has the probe images.
STEREO = True
#: Rays swept at once (a block's lookups: rays x depths x views).
_BLOCK_RAYS = 256


def fibonacci_directions(n: int) -> NDArray[np.float64]:
    """``n`` unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    y = 1.0 - 2.0 * k / n
    rad = np.sqrt(np.maximum(0.0, 1.0 - y * y))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([rad * np.cos(phi), y, rad * np.sin(phi)], axis=1)


def _lookup(maps: NDArray, positions: NDArray, pts: NDArray) -> NDArray[np.float32]:
    """Log luminance (V, P) each view (maps (V, H, W)) sees towards world points ``pts`` (P, 3),
    bilinear, unseen texels left out; NaN where none is seen. The lat-long convention of
    :func:`usdibl.probe.latlong.world_to_latlong`, in float32 (the maps' precision)."""
    nv, h, w = maps.shape
    dv = (pts[None, :, :] - positions[:, None, :]).astype(np.float32)
    x, y, z = dv[..., 0], dv[..., 1], dv[..., 2]
    n = np.sqrt(x * x + y * y + z * z)
    with np.errstate(invalid="ignore", divide="ignore"):
        lat = np.arcsin(np.clip(np.where(n > 0, y / np.where(n > 0, n, 1), 0), -1, 1))
    u = np.mod((np.float32(math.pi) - np.arctan2(x, np.where(n > 0, z, 1))) / np.float32(2 * math.pi), 1)
    v = (np.float32(0.5 * math.pi) - lat) / np.float32(math.pi)
    fxx = u * w - 0.5
    yy = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(fxx).astype(np.int64)
    y0 = np.minimum(np.floor(yy).astype(np.int64), h - 1)
    fx, fy = fxx - x0, yy - y0
    base = (np.arange(nv) * h)[:, None]
    val0 = np.nan_to_num(maps, nan=0.0).ravel()
    ok0 = np.isfinite(maps).astype(np.float32).ravel()
    acc = np.zeros(x.shape, np.float32)
    wsum = np.zeros(x.shape, np.float32)
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        row = (base + np.minimum(y0 + dy, h - 1)) * w
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            idx = row + np.mod(x0 + dx, w)
            wt = wy * wx * ok0[idx]
            acc += val0[idx] * wt
            wsum += wt
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum > 1e-6, acc / np.maximum(wsum, 1e-12), np.nan).astype(np.float32)


def _best_k(maps: NDArray, positions: NDArray, ref: int, o: NDArray, d: NDArray, t: NDArray, lref: NDArray
            ) -> NDArray[np.float64]:
    """Best-k scores (R, T) of rays ``o + t d`` (world; ``t`` (R, T)) of view ``ref``."""
    r, nt = t.shape
    pts = (o[None, :] + t[:, :, None] * d[:, None, :]).reshape(-1, 3)
    others = np.flatnonzero(np.arange(len(positions)) != ref)
    vals = _lookup(maps[others], positions[others], pts)                       # (V', P)
    to_v = pts[None, :, :] - positions[others][:, None, :]
    cosp = np.einsum("vpk,pk->vp", to_v, np.repeat(d, nt, axis=0)) / np.maximum(np.linalg.norm(to_v, axis=2), 1e-9)
    ok = np.isfinite(vals) & (cosp < math.cos(math.radians(MIN_PARALLAX_DEG)))
    dev = np.where(ok, np.minimum((vals - np.repeat(lref, nt)[None, :]) ** 2, CLIP_LOG ** 2), np.inf)
    if dev.shape[0] < K_BEST:
        return np.full((r, nt), np.inf)
    n = ok.sum(axis=0)
    k = np.maximum(K_BEST, np.ceil(BEST_SHARE * n)).astype(np.int64)
    srt = np.sort(dev, axis=0)
    csum = np.cumsum(np.where(np.isfinite(srt), srt, 0.0), axis=0)
    kk = np.minimum(k, dev.shape[0]) - 1
    out = csum[kk, np.arange(dev.shape[1])] / (kk + 1)
    return np.where(n >= k, out, np.inf).reshape(r, nt)


def _bright_margin(maps: NDArray) -> NDArray[np.float32]:
    """1 where a map's texel is brighter than :data:`MAX_BRIGHTNESS` times the maps' median, or
    within :data:`BRIGHT_MARGIN_TEXELS` of such a texel (its row wraps around), else 0."""
    from scipy import ndimage

    bright = np.nan_to_num(maps, nan=-np.inf) > math.log(MAX_BRIGHTNESS) + float(np.nanmedian(maps))
    k = 2 * BRIGHT_MARGIN_TEXELS + 1
    out = ndimage.maximum_filter(bright.astype(np.uint8), size=(1, k, k), mode="wrap")
    return out.astype(np.float32)


def _room_exit(o: NDArray, d: NDArray, lo: NDArray, hi: NDArray) -> NDArray[np.float64]:
    """Distance along room-frame rays from ``o`` (inside [lo, hi]) to the box's surface."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    return np.min(t, axis=1)


def sweep_rays(maps: NDArray, positions: NDArray, ref: int, dirs: NDArray, t_face: NDArray, tol: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, int]]:
    """Depths (NaN: none found) and scores of view ``ref``'s rays ``dirs`` (world) against the
    room face at ``t_face``: steps 1 - 3 of the module's description."""
    o = positions[ref]
    lref = _lookup(maps[ref:ref + 1], o[None], o[None] + dirs)[0]
    depth, score = np.full(len(dirs), np.nan), np.full(len(dirs), np.nan)
    counts = {"rays": len(dirs), "swept": 0}
    glare = _lookup(_bright_margin(maps[ref:ref + 1]), o[None], o[None] + dirs)[0] > 0
    cand = np.flatnonzero(np.isfinite(lref) & ~glare & (t_face > T_MIN_M + FRONT_MARGIN_TOL * tol * 2))
    if not len(cand):
        return depth, score, counts
    s_room = _best_k(maps, positions, ref, o, dirs[cand], t_face[cand, None], lref[cand])[:, 0]
    cand = cand[~(s_room <= ROOM_EXPLAINED)]
    s_room = s_room[~(s_room <= ROOM_EXPLAINED)]
    counts["swept"] = len(cand)
    for a in range(0, len(cand), _BLOCK_RAYS):
        c, sr = cand[a:a + _BLOCK_RAYS], s_room[a:a + _BLOCK_RAYS]
        far = t_face[c] - FRONT_MARGIN_TOL * tol
        ts = T_MIN_M * (far[:, None] / T_MIN_M) ** np.linspace(0.0, 1.0, DEPTH_STEPS)[None, :]
        s = _best_k(maps, positions, ref, o, dirs[c], ts, lref[c])
        k = np.argmin(s, axis=1)
        best = s[np.arange(len(c)), k]
        with np.errstate(invalid="ignore"):
            med = np.median(np.where(np.isfinite(s), s, CLIP_LOG ** 2), axis=1)
            ok = (best <= MAX_SCORE) & ((best + SCORE_FLOOR) * MIN_CONTRAST <= np.minimum(med, np.where(
                np.isfinite(sr), sr, CLIP_LOG ** 2)))
        ok &= (k > 0) & (k < DEPTH_STEPS - 1)
        depth[c[ok]] = ts[np.flatnonzero(ok), k[ok]]
        score[c[ok]] = best[ok]
    return depth, score, counts


def sight_depths(views, r: NDArray, lo: NDArray, hi: NDArray, tol: float, targets: NDArray
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Where each capture position's ray towards each of the room-frame ``targets`` finds its
    surface photo-consistently: depths (V, P) along the ray (m; the room face's distance where
    the face explains the ray, :data:`ROOM_EXPLAINED`; NaN: no clear minimum, or the view
    outside the room) and the targets' distances (V, P). Steps 1 - 3 of the module's
    description on those rays only."""
    r = np.asarray(r, dtype=np.float64)
    maps = np.asarray(views.log_lum[..., 0], dtype=np.float32)
    pos = np.asarray(views.positions, dtype=np.float64)
    tq = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    depth = np.full((len(pos), len(tq)), np.nan)
    dist = np.full((len(pos), len(tq)), np.nan)
    if len(pos) <= K_BEST or not len(tq):
        return depth, dist
    for v in range(len(pos)):
        oq = pos[v] @ r
        if np.any(oq <= lo) or np.any(oq >= hi):
            continue
        rel = tq - oq
        dist[v] = np.linalg.norm(rel, axis=1)
        dq = rel / np.maximum(dist[v], 1e-12)[:, None]
        t_face = _room_exit(np.broadcast_to(oq, dq.shape), dq, lo, hi)
        dw = dq @ r.T
        lref = _lookup(maps[v:v + 1], pos[v][None], pos[v] + dw)[0]
        s_room = _best_k(maps, pos, v, pos[v], dw, t_face[:, None], lref)[:, 0]
        found, _, _ = sweep_rays(maps, pos, v, dw, t_face, tol)
        depth[v] = np.where(s_room <= ROOM_EXPLAINED, t_face, found)
    return depth, dist


def stereo_points(views, r: NDArray, lo: NDArray, hi: NDArray, tol: float, *, directions: int = DIRECTIONS
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, Any]]:
    """Surface points in front of the fitted room faces, from the probe images.

    Parameters
    ----------
    views : ProbeViews
        The capture's direction maps (:func:`.face_sweep.probe_views`; the first channel is
        used).
    r : (3, 3) array_like
        world_from_room.
    lo, hi : (3,) array_like
        The fitted room box (room frame).
    tol : float
        The fit's tolerance (m).
    directions : int
        Rays per capture position.

    Returns
    -------
    points : (N, 3) ndarray
        World points.
    scores : (N,) ndarray
        Their best-k scores (ln^2).
    stats : dict
        Rays, rays swept (not explained by the room) and points found.
    """
    r = np.asarray(r, dtype=np.float64)
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    maps = np.asarray(views.log_lum[..., 0], dtype=np.float32)
    pos = np.asarray(views.positions, dtype=np.float64)
    dirs = fibonacci_directions(int(directions))
    pts, scs, refs = [], [], []
    stats = {"rays": 0, "swept": 0, "raw_points": 0, "points": 0, "views": len(pos)}
    if len(pos) <= K_BEST:
        return np.zeros((0, 3)), np.zeros(0), stats
    for v in range(len(pos)):
        oq = pos[v] @ r
        if np.any(oq <= lo) or np.any(oq >= hi):
            continue   # a position outside the fitted room sees it from outside
        t_face = _room_exit(np.broadcast_to(oq, dirs.shape), dirs @ r, lo, hi)
        depth, score, counts = sweep_rays(maps, pos, v, dirs, t_face, tol)
        stats["rays"] += counts["rays"]
        stats["swept"] += counts["swept"]
        ok = np.isfinite(depth)
        pts.append(pos[v] + depth[ok, None] * dirs[ok])
        scs.append(score[ok])
        refs.append(np.full(int(ok.sum()), v))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0), stats
    points, scores = np.concatenate(pts), np.concatenate(scs)
    keep = confirmed_points(points, np.concatenate(refs), CONFIRM_TOL * tol)
    stats.update(raw_points=int(len(points)), points=int(keep.sum()))
    log.info("stereo: %d points (%d before the cross-check) from %d rays (%d swept)", int(keep.sum()), len(points),
             stats["rays"], stats["swept"])
    return points[keep], scores[keep], stats


def confirmed_points(points: NDArray, refs: NDArray, radius: float) -> NDArray[np.bool_]:
    """Which points have points from at least :data:`MIN_OTHER_REFS` other reference views
    (``refs``) within ``radius``."""
    from scipy.spatial import cKDTree

    if not len(points):
        return np.zeros(0, bool)
    nb = cKDTree(points).query_ball_point(points, radius)
    return np.array([len(set(refs[n].tolist()) - {int(refs[i])}) >= MIN_OTHER_REFS for i, n in enumerate(nb)], bool)


def with_stereo_points(p: NDArray, q: NDArray, rest: NDArray, room, viewpoints
                       ) -> tuple[NDArray, NDArray, NDArray, NDArray | None, dict[str, Any]]:
    """The furniture candidates with the stereo points (:func:`stereo_points`) inside the room
    box appended: ``p`` (world), ``q`` (room frame), ``rest`` (the candidates' indices, the new
    points among them), the mask of the stereo points over ``q`` (None without any) and the
    stereo stats. ``viewpoints`` without images (or :data:`STEREO` False): unchanged."""
    from .face_sweep import ProbeViews

    if not STEREO or not isinstance(viewpoints, ProbeViews) or not len(viewpoints):
        return p, q, rest, None, {}
    pts, _, stats = stereo_points(viewpoints, room.world_from_room, room.lo, room.hi, room.tolerance)
    qs = pts @ np.asarray(room.world_from_room, dtype=np.float64)
    inside = np.all((qs > room.lo + room.tolerance) & (qs < room.hi - room.tolerance), axis=1)
    pts, qs = pts[inside], qs[inside]
    stats["appended"] = int(len(pts))
    if not len(pts):
        return p, q, rest, None, stats
    n = len(q)
    return (np.vstack([p, pts]), np.vstack([q, qs]), np.r_[rest, n + np.arange(len(qs))],
            np.r_[np.zeros(n, bool), np.ones(len(qs), bool)], stats)
