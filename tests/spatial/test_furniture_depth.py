"""A stereo box as deep as its front is grown through the space the probes do not see through.

Analytic room (6 x 3 x 6 m) with one cabinet; the capture positions stand in front of it, above
its top. The rays and the depth of their surface are exact (ray-box intersection), in place of
depth from focus along them (whose own test is ``test_carving.py``).
"""
from __future__ import annotations

import numpy as np
from cabinet_room import HI, LO, STEP, TOL, sight_rays

from usdibl.spatial.geom.carving import SightRays
from usdibl.spatial.geom.furniture import (
    GROW_BAND_TOLERANCES,
    GROW_MAX_M,
    RoomFrame,
    grow_depth,
    slab_evidence,
)


def _rays(cab_lo: np.ndarray, cab_hi: np.ndarray) -> SightRays:
    return sight_rays(cab_lo, cab_hi)


def _evidence(rays: SightRays):
    band = GROW_BAND_TOLERANCES * TOL
    return lambda lo, hi, _box: slab_evidence(rays, lo, hi, band, band)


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
