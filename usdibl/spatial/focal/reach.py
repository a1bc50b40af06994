"""How far the focal volume must reach: out to where the bright rays of the capture meet.

The focal volume used to reach a fixed ``max_distance`` (3 m) along every ray, the sample
room's size: in a 7 - 10 m set the lamps lie 3 - 6 m from the probe grid and were never in the
volume. :func:`room_reach` lets the data say how far: the rays of a local light converge on it
from every capture position, so pairs of bright rays (at or above the scene's automatic light
threshold, :func:`usdibl.spatial.light_extraction.threshold.auto_threshold`) from different
positions that nearly meet (:func:`_pair_points`) mark where the lights are; parallel rays (the
sun, a sky through a window) meet nowhere and add nothing. The grid holds

- every ray's first ``base_m`` (3 m, as before: the surfaces around the capture), and
- the dense meeting points (cells of :data:`CELL_M` holding :data:`CELL_MIN_POINTS`), plus
  :data:`MARGIN_M`,

capped at ``cap_m`` from the capture's centre. The pairing takes :data:`PAIR_RAYS` of the bright
rays, evenly; a lamp seen by a few hundred of a hundred thousand bright rays (family seed 20: a
ball with 297 of 98,893, behind three large lights) gets a handful of them and no dense cell, so
it fell outside the grid. Up to :data:`PAIR_ROUNDS` rounds therefore pair again the bright rays
that pass through no dense cell of the rounds before (:func:`_unexplained`): the lights already
found drop out and the next one gets the sample. The dense cells are grouped into connected
clusters, and a cluster counts only when the rays whose meetings fill it come from at least
:data:`MIN_POSITIONS` capture positions (:func:`_dense_points`): the rays of two positions cross
somewhere whatever they see, and the later rounds, left with a light's edge rays and the rays
through a window, found such crossings metres outside the room (tenth session: family seed 11 at
z 7.0 m in a room reaching 2.6 m, seed 16 at y 4.5 - 6.8 m under a 2.6 m ceiling); the grid grew
to hold them, its voxels coarsened to fit the memory budget, and the light search spent minutes
on regions there. The fine grid's memory budget stays with
:func:`usdibl.spatial.focal_stage.plan_grid` (it coarsens the voxel to fit and says so; the
kernel refuses a grid over its limit with its own message).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError
from .grid import as_rays, bounds_from_rays

__all__ = ["RoomReach", "room_reach", "REACH_CAP_M", "FALLBACK_M"]

log = logging.getLogger(__name__)

#: Farthest reach from the capture's centre, metres (12: the family's rooms are at most 10 m
#: across; a larger set gives --max-distance or --bounds).
REACH_CAP_M = 12.0
#: The reach every ray gets (metres): the old fixed ``max_distance``, the surfaces around the
#: capture; also the whole reach when the bright rays meet nowhere.
FALLBACK_M = 3.0
#: Bright rays paired (2000: 4 M pairs in blocks; a light seen by a few hundred bright rays from
#: several positions gives hundreds of meeting points).
PAIR_RAYS = 2000
#: Pairing rounds at most (each over the bright rays the earlier rounds' dense cells do not
#: explain); a round that finds no new dense cell ends the search.
PAIR_ROUNDS = 3
#: Fewest unexplained bright rays for another round (fewer cannot give MIN_POINTS meetings of
#: MIN_MEETINGS each from several positions).
MIN_ROUND_RAYS = 50
#: Rows of one block of pairs (300 x 3000 pairs of float64 triples: about 100 MiB at once).
PAIR_BLOCK = 300
#: Two rays meet when their directions differ by at least this (2 degrees: parallel rays have no
#: meeting point; the sun's disc spans 0.5 degree, the family's 1.5) ...
MIN_PAIR_DEG = 2.0
#: ... and they pass within MISS_M + MISS_SLOPE x depth of each other (5 cm plus 1 %: a pixel
#: of a 512-wide panorama spans 1.2 % of its depth).
MISS_M = 0.05
MISS_SLOPE = 0.01
#: Fewest meetings of a ray for its median depth to count.
MIN_MEETINGS = 5
#: Fewest rays with a meeting point for them to set the reach.
MIN_POINTS = 20
#: Meeting points count where they are dense: in cells of CELL_M holding at least
#: CELL_MIN_POINTS rays' points (a light's rays meet on it again and again; chance meetings of sky
#: or wall-edge rays scatter).
CELL_M = 0.25
CELL_MIN_POINTS = 5
#: Where no cell of CELL_M is dense, the cells are doubled up to CELL_MAX_M: a lamp 6 m from the
#: probes seen in a 128-wide panorama (a pixel spans 30 cm there) by a few dozen bright rays
#: meets them scattered over 0.4 m (family seed 5: 53 meeting points, none five to a 25 cm cell,
#: their median 17 cm from the disk's centre); 1 m stays below the largest lights (1.5 m).
CELL_MAX_M = 1.0
#: Fewest capture positions whose rays fill a cluster of dense cells for it to count (3: a point
#: seen from two positions is where two bundles cross; every light of the 24-room family is seen
#: from 8 - 27 positions, the spurious crossings from 1 - 2). Positions are the rays' frames
#: (a mirror ball's rays each start on the ball), or their origins when no frames are given.
MIN_POSITIONS = 3
#: Margin around the meeting points, metres (0.5: the largest lights are 1.5 m, and the point
#: where two rays meet may be anywhere on the light).
MARGIN_M = 0.5


@dataclass(frozen=True)
class RoomReach:
    """The grid bounds for a capture and where they came from.

    Attributes
    ----------
    bounds : ((3,), (3,))
        Grid bounds (min, max), metres: the room grown by the margin, probes inside.
    room_bounds : ((3,), (3,))
        Where the bright rays meet (the lights' range), metres; without meeting points the
        bounds themselves.
    method : str
        How the bounds were found.
    statistics : mapping
        The bright-ray threshold and its statistics, rays paired, meeting points, cap.
    """

    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    room_bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    method: str
    statistics: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"bounds": [list(self.bounds[0]), list(self.bounds[1])],
                "room_bounds": [list(self.room_bounds[0]), list(self.room_bounds[1])],
                "method": self.method, "statistics": dict(self.statistics)}


def _unexplained(o: NDArray, d: NDArray, cells: NDArray, cell: float, cap: float) -> NDArray[np.bool_]:
    """Which rays pass through none of the cubes ``cells`` (their minimum corners, edge ``cell``)
    within ``cap`` of their origin (slab test, in blocks of rays)."""
    out = np.ones(len(o), bool)
    if len(cells) == 0:
        return out
    lo, hi = cells[None], cells[None] + cell
    for s0 in range(0, len(o), 4096):
        oi, di = o[s0:s0 + 4096, None, :], d[s0:s0 + 4096, None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - oi) / di, (hi - oi) / di
        # an axis the ray runs parallel to: inside the slab (all t) or outside (none)
        t1 = np.where(di == 0, np.where((oi >= lo) & (oi <= hi), -np.inf, np.inf), t1)
        t2 = np.where(di == 0, np.where((oi >= lo) & (oi <= hi), np.inf, -np.inf), t2)
        t_near = np.max(np.minimum(t1, t2), axis=2)
        t_far = np.min(np.maximum(t1, t2), axis=2)
        hit = (t_far >= np.maximum(t_near, 0.0)) & (np.maximum(t_near, 0.0) <= cap)
        out[s0:s0 + 4096] = ~hit.any(axis=1)
    return out


def _dense_points(pts: NDArray, pos: NDArray) -> tuple[NDArray, NDArray, float, int]:
    """The meeting points in dense cells (CELL_M, doubled up to CELL_MAX_M while none is dense)
    whose connected cluster of dense cells holds points of at least :data:`MIN_POSITIONS`
    capture positions (``pos``: each point's position), the kept cells' minimum corners, the cell
    size, and how many clusters were dropped for too few positions."""
    from scipy import ndimage

    cell = CELL_M
    while True:
        keys, inv, cnt = np.unique(np.floor(pts / cell).astype(np.int64), axis=0, return_inverse=True,
                                   return_counts=True)
        inv = inv.reshape(-1)
        is_dense = cnt >= CELL_MIN_POINTS
        if is_dense.any() or cell * 2 > CELL_MAX_M + 1e-9:
            break
        cell *= 2
    if not is_dense.any():
        return np.zeros((0, 3)), np.zeros((0, 3)), cell, 0
    # clusters: the dense cells' 26-connected components
    dk = keys[is_dense]
    lo = dk.min(axis=0)
    occupied = np.zeros(dk.max(axis=0) - lo + 1, bool)
    occupied[tuple((dk - lo).T)] = True
    labels, n = ndimage.label(occupied, np.ones((3, 3, 3), bool))
    cluster = np.zeros(len(keys), np.int64)
    cluster[is_dense] = labels[tuple((dk - lo).T)]
    point_cluster = cluster[inv]
    # the positions behind each cluster's points
    pairs = np.unique(np.stack([point_cluster, pos], axis=1)[point_cluster > 0], axis=0)
    positions = np.bincount(pairs[:, 0], minlength=n + 1)
    keep = positions >= MIN_POSITIONS
    keep[0] = False
    return (pts[keep[point_cluster]], keys[keep[cluster]].astype(np.float64) * cell, cell,
            int(np.count_nonzero(~keep[1:])))


def _subsample(n: int, limit: int) -> NDArray[np.int64]:
    return np.arange(n) if n <= limit else np.linspace(0, n - 1, limit).astype(np.int64)


def _pair_points(o: NDArray, d: NDArray, g: NDArray, cap: float) -> tuple[NDArray, NDArray]:
    """Where each bright ray meets the others: (K, 3) points at the median depth (along the ray)
    of its meetings with rays from other capture positions (closest approach of pairs at least
    :data:`MIN_PAIR_DEG` apart, in front of both origins, within ``cap``, missing each other by
    at most ``MISS_M + MISS_SLOPE x depth``), for rays with at least :data:`MIN_MEETINGS`. Rays
    that hit one spot of a lamp meet on it; those hitting different spots of a large panel meet
    in front of it or behind it at random, so the median lies on it. Also returns the (K,) rows
    of ``o`` the points belong to."""
    out, rows_out = [], []
    sin2 = math.sin(math.radians(MIN_PAIR_DEG)) ** 2
    for s0 in range(0, len(o), PAIR_BLOCK):
        oi, di, gi = o[s0:s0 + PAIR_BLOCK, None, :], d[s0:s0 + PAIR_BLOCK, None, :], g[s0:s0 + PAIR_BLOCK, None]
        w0 = oi - o[None]
        b = np.sum(di * d[None], axis=2)
        den = 1.0 - b * b
        dd = np.sum(di * w0, axis=2)
        e = np.sum(d[None] * w0, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            si = (b * e - dd) / den
            tj = (e - b * dd) / den
        ok = (gi != g[None]) & (den >= sin2) & (si > 0) & (tj > 0) & (si <= cap) & (tj <= cap)
        pi = oi + si[..., None] * di
        pj = o[None] + tj[..., None] * d[None]
        miss = np.linalg.norm(pi - pj, axis=2)
        ok &= miss <= MISS_M + MISS_SLOPE * np.maximum(si, tj)
        rows = np.count_nonzero(ok, axis=1) >= MIN_MEETINGS
        if rows.any():
            with np.errstate(all="ignore"):
                depth = np.nanmedian(np.where(ok[rows], si[rows], np.nan), axis=1)
            out.append(o[s0:s0 + PAIR_BLOCK][rows] + depth[:, None] * d[s0:s0 + PAIR_BLOCK][rows])
            rows_out.append(s0 + np.flatnonzero(rows))
    if not out:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(out), np.concatenate(rows_out)


def _positions(frames: ArrayLike | None, n: int, bright: NDArray, ob: NDArray) -> NDArray[np.int64]:
    """The capture position of each bright ray: its frame, or (without frames) its origin to
    0.1 mm."""
    if frames is None:
        return np.unique(np.round(ob, 4), axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)
    fr = np.asarray(frames).reshape(-1)
    if fr.size != n:
        raise VolumeError(f"room reach: frames has {fr.size} entries for {n} rays")
    return fr[bright].astype(np.int64)


def room_reach(origins: ArrayLike, dirs: ArrayLike, luminance: ArrayLike, solid_angle: ArrayLike, *,
               cap_m: float = REACH_CAP_M, base_m: float = FALLBACK_M,
               frames: ArrayLike | None = None) -> RoomReach:
    """Grid bounds that hold every local light the bright rays converge on (module notes).

    Parameters
    ----------
    origins, dirs : (N, 3) array_like
        The capture's rays.
    luminance, solid_angle : (N,) array_like
        Their luminance (nits) and solid angle (sr): the bright rays are those at or above
        :func:`usdibl.spatial.light_extraction.threshold.auto_threshold`.
    cap_m : float
        Farthest reach from the capture positions' centre, metres.
    base_m : float
        The reach every ray gets in any case (the surfaces around the capture), metres.

    Raises
    ------
    VolumeError
        No valid ray, or a non-positive cap.
    """
    from ..light_extraction.threshold import auto_threshold

    if not (math.isfinite(float(cap_m)) and cap_m > 0 and math.isfinite(float(base_m)) and base_m > 0):
        raise VolumeError(f"room reach: cap_m and base_m must be finite and > 0, got {cap_m!r}, {base_m!r}")
    o, d = as_rays(origins, dirs)
    o = o.astype(np.float64)
    d = d.astype(np.float64)
    y = np.asarray(luminance, dtype=np.float64).reshape(-1)
    ok = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1) & np.isfinite(y) & (np.linalg.norm(d, axis=1) > 0)
    if not ok.any():
        raise VolumeError("room reach: no valid ray (all are non-finite or zero)")
    lo, hi = bounds_from_rays(o[ok], d[ok], max_distance=float(base_m))
    tau, tstats = auto_threshold(y[ok], np.asarray(solid_angle, dtype=np.float64).reshape(-1)[ok])
    bright = np.flatnonzero(ok & (y >= tau)) if tau > 0 else np.zeros(0, np.int64)
    centre = o[ok].mean(axis=0)
    ob_all, db_all = o[bright], d[bright] / np.linalg.norm(d[bright], axis=1, keepdims=True)
    g_all = _positions(frames, y.size, bright, ob_all)
    stats: dict[str, Any] = {"threshold": tau, "bright_rays": int(bright.size), "cap_m": float(cap_m),
                             "base_m": float(base_m), "threshold_statistics": tstats}
    base = (tuple(lo.tolist()), tuple(hi.tolist()))
    # pairing rounds: each over the bright rays no dense cell of the earlier rounds explains
    todo = np.arange(bright.size)
    dense_parts, rounds = [], []
    for _ in range(PAIR_ROUNDS):
        if todo.size < (MIN_ROUND_RAYS if rounds else 1):
            break
        pick = todo[_subsample(todo.size, PAIR_RAYS)]
        pts, rows = _pair_points(ob_all[pick], db_all[pick], g_all[pick], float(cap_m))
        rnd: dict[str, Any] = {"rays": int(todo.size), "paired": int(pick.size), "rays_meeting": int(len(pts))}
        rounds.append(rnd)
        if len(pts) < MIN_POINTS:
            break
        dense, cells, cell, dropped = _dense_points(pts, g_all[pick][rows])
        rnd.update(dense_cells=int(len(cells)), cell_m=cell, clusters_dropped=dropped)
        if len(dense) == 0:
            break
        dense_parts.append(dense)
        rnd["lights_bounds"] = [dense.min(axis=0).tolist(), dense.max(axis=0).tolist()]
        todo = todo[_unexplained(ob_all[todo], db_all[todo], cells, cell, float(cap_m))]
    stats["rounds"] = rounds
    if not rounds or rounds[0]["rays_meeting"] < MIN_POINTS:
        return RoomReach(base, base, f"rays within {base_m:g} m (bright rays meet nowhere)", stats)
    if not dense_parts:
        return RoomReach(base, base, f"rays within {base_m:g} m (bright rays meet nowhere densely)", stats)
    dense = np.concatenate(dense_parts)
    plo, phi = dense.min(axis=0), dense.max(axis=0)
    glo = np.maximum(np.minimum(lo, plo - MARGIN_M), centre - cap_m)
    ghi = np.minimum(np.maximum(hi, phi + MARGIN_M), centre + cap_m)
    stats["lights_bounds"] = [plo.tolist(), phi.tolist()]
    log.info("focal reach: bright rays meet within %s .. %s m (%d dense meeting points, %d round(s)); "
             "grid %s .. %s m", np.round(plo, 2).tolist(), np.round(phi, 2).tolist(), len(dense), len(rounds),
             np.round(glo, 2).tolist(), np.round(ghi, 2).tolist())
    return RoomReach((tuple(glo.tolist()), tuple(ghi.tolist())), (tuple(plo.tolist()), tuple(phi.tolist())),
                     f"rays within {base_m:g} m and where the bright rays meet", stats)
