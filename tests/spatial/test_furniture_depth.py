"""A stereo box as deep as its front is grown through the space the probes do not see through.

Analytic room (6 x 3 x 6 m) with one cabinet; the capture positions stand in front of it, above
its top. The rays and the depth of their surface are exact (ray-box intersection), in place of
depth from focus along them (whose own test is ``test_carving.py``).
"""
from __future__ import annotations

import numpy as np

from usdibl.spatial.geom.carving import SightRays, fibonacci_dirs
from usdibl.spatial.geom.furniture import GROW_BAND_TOLERANCES, GROW_MAX_M, RoomFrame, grow_depth, slab_evidence

LO, HI, TOL = np.array([-3.0, 0.0, -3.0]), np.array([3.0, 3.0, 3.0]), 0.05
STEP = 3 * TOL


def _views() -> np.ndarray:
    x, z = np.meshgrid([0.0, 0.8, 1.6], [-1.0, 0.0, 1.0], indexing="ij")
    return np.stack([x.ravel(), np.full(x.size, 1.4), z.ravel()], axis=1)


def _slab(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
        tn = np.nanmax(np.minimum(t0, t1), axis=1)
        tf = np.nanmin(np.maximum(t0, t1), axis=1)
    return np.where((tf >= tn) & (tn > 0), tn, np.inf)


def _rays(cab_lo: np.ndarray, cab_hi: np.ndarray) -> SightRays:
    """Every lattice direction from every view, the depth of its first surface (cabinet or room)."""
    dirs = fibonacci_dirs(4096)
    o_all, d_all, t_all = [], [], []
    for v in _views():
        o = np.broadcast_to(v, dirs.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            exit_room = np.nanmin(np.maximum((LO - o) / dirs, (HI - o) / dirs), axis=1)
        t = np.minimum(_slab(o, dirs, cab_lo, cab_hi), exit_room)
        o_all.append(o)
        d_all.append(dirs)
        t_all.append(t)
    return SightRays(np.concatenate(o_all), np.concatenate(d_all), np.concatenate(t_all))


def _evidence(rays: SightRays):
    band = GROW_BAND_TOLERANCES * TOL
    return lambda lo, hi: slab_evidence(rays, lo, hi, band, band)


def _room() -> RoomFrame:
    return RoomFrame(np.eye(4)[:3, :3], LO, HI, TOL)


def test_front_only_cabinet_grows_to_its_true_depth():
    # a cabinet 1.2 m deep (x -2.0 .. -0.8, 0.9 m high) whose stereo points lie on its front and
    # top edge only: the fitted box (5 - 95 % of them) is 0.3 m deep
    true_lo, true_hi = np.array([-2.0, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
    blo, bhi = np.array([-1.1, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
    glo, ghi, info = grow_depth(blo, bhi, _room(), _evidence(_rays(true_lo, true_hi)), [], step=STEP)
    assert set(info["grown_m"]) == {"x-"}, info   # the front and the sides are seen: they stay
    assert abs(glo[0] - true_lo[0]) <= STEP + TOL, glo
    np.testing.assert_allclose(ghi, bhi)
    np.testing.assert_allclose(glo[1:], blo[1:])


def test_box_whose_back_is_seen_free_stays_shallow():
    # the same fitted box, and the cabinet really is 0.3 m deep: the probes see the floor behind it
    blo, bhi = np.array([-1.1, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
    glo, ghi, info = grow_depth(blo, bhi, _room(), _evidence(_rays(blo, bhi)), [], step=STEP)
    assert all(v <= STEP + 1e-9 for v in info["grown_m"].values()), info
    assert glo[0] >= blo[0] - STEP - 1e-9 and ghi[0] <= bhi[0] + STEP + 1e-9


def test_growth_bounded_by_another_box_and_the_cap():
    # behind the cabinet another box (x -1.6 .. -1.4): growth stops at its near face; an
    # unbounded, never-seen-free space: at most GROW_MAX_M
    true_lo, true_hi = np.array([-2.9, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
    blo, bhi = np.array([-1.1, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
    rays = _rays(true_lo, true_hi)
    other = (np.array([-1.6, 0.0, -0.3]), np.array([-1.4, 0.9, 0.3]))
    glo, _, _ = grow_depth(blo, bhi, _room(), _evidence(rays), [other], step=STEP)
    assert glo[0] >= -1.4 - 1e-9 and glo[0] <= -1.4 + STEP, glo
    glo, _, info = grow_depth(blo, bhi, _room(), _evidence(rays), [], step=STEP)
    assert info["grown_m"]["x-"] <= GROW_MAX_M + 1e-9 and glo[0] <= blo[0] - GROW_MAX_M + STEP, glo
