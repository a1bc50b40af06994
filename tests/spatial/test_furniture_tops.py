"""A box's unseen back, grown under a top that the probes see only at a glancing angle.

Analytic room (6 x 3 x 6 m) with one cabinet (x -2.0 .. -0.8, 0.9 m high); the capture
positions stand in front of it (x 0 .. 1.6), above its top. The rays and the depth of their
first surface are exact (ray-box intersection), except that a ray meeting the top at less than
:data:`GLANCE_DEG` is given the surface beyond it (floor or wall): at a glancing angle the top's
photo-consistency spreads along the ray, the full-size family's failure (seeds 16 and 19: over
the true top 0.57 - 0.71 of the rays see through, past its back 0.80). The fitted box is its
front's stereo points only, 0.3 m deep.
"""
from __future__ import annotations

import numpy as np
import pytest
from cabinet_room import HI, LO, STEP, TOL, sight_rays, views

import usdibl.spatial.geom.furniture as furniture
from usdibl.spatial.geom.carving import SightRays
from usdibl.spatial.geom.furniture import (
    GROW_BAND_TOLERANCES,
    RoomFrame,
    grow_depth,
    slab_evidence,
)

GLANCE_DEG = 12.0
TRUE_LO, TRUE_HI = np.array([-2.0, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
FIT_LO, FIT_HI = np.array([-1.1, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
#: the irradiance test point over the back of the cabinet's top (0.3 m above it)
POINT = np.array([-1.85, 1.2, 0.0])


def _rays(cab_lo: np.ndarray, cab_hi: np.ndarray) -> SightRays:
    return sight_rays(cab_lo, cab_hi, GLANCE_DEG)


def _grow(rays: SightRays, unseen: bool, monkeypatch) -> tuple[np.ndarray, np.ndarray, dict]:
    monkeypatch.setattr(furniture, "GROW_UNSEEN", unseen)
    band = GROW_BAND_TOLERANCES * TOL
    room = RoomFrame(np.eye(3), LO, HI, TOL)
    return grow_depth(FIT_LO, FIT_HI, room, lambda lo, hi, _box: slab_evidence(rays, lo, hi, band, band), [],
                      step=STEP, views=views())


def _over_top(lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(np.all(POINT[[0, 2]] >= lo[[0, 2]]) and np.all(POINT[[0, 2]] <= hi[[0, 2]]) and POINT[1] > hi[1])


@pytest.fixture(scope="module")
def cabinet_rays() -> SightRays:
    return _rays(TRUE_LO, TRUE_HI)


def test_unseen_back_reaches_the_true_back(cabinet_rays, monkeypatch):
    # with the seen faces' share the growth stops where the glancing rays are most: the point over
    # the back of the top sees past the box; with the unseen back's share the box reaches its back
    lo0, hi0, _ = _grow(cabinet_rays, False, monkeypatch)
    assert lo0[0] > TRUE_LO[0] + STEP and not _over_top(lo0, hi0), lo0
    lo1, hi1, info = _grow(cabinet_rays, True, monkeypatch)
    assert set(info["grown_m"]) == {"x-"}, info   # the front (and the sides) are seen: they stay
    assert abs(lo1[0] - TRUE_LO[0]) <= STEP + TOL, lo1
    assert _over_top(lo1, hi1) and abs(hi1[1] - TRUE_HI[1]) <= TOL   # the top under the point, at its height
    np.testing.assert_allclose(hi1, FIT_HI)


def test_shallow_box_with_unseen_back_stays_shallow(monkeypatch):
    # the cabinet really is 0.3 m deep: the floor behind it is seen, the back does not move past a slab
    lo, hi, info = _grow(_rays(FIT_LO, FIT_HI), True, monkeypatch)
    assert lo[0] >= FIT_LO[0] - STEP - 1e-9, (lo, info)
    assert not _over_top(lo, hi)


@pytest.mark.parametrize("true_depth", [0.3, 0.6, 1.2])
def test_box_seen_from_one_side_takes_its_depth_from_the_growth(true_depth, monkeypatch):
    # only the cabinet's front was seen (its stereo points 0.1 m deep): cluster_box extends it by
    # ONE_SIDED_DEPTH (1 m) whatever its depth; grown from its thin extent, it is as deep as the
    # free space behind it says (family seeds 18 and 20: 0.82 and 0.51 m deep, extended to the wall
    # and to 1.0 m; grown, 0.83 and 0.67 m)
    monkeypatch.setattr(furniture, "GROW_UNSEEN", True)
    true_lo = TRUE_HI - np.array([true_depth, TRUE_HI[1], TRUE_HI[2] - TRUE_LO[2]])
    rays = _rays(true_lo, TRUE_HI)
    band = GROW_BAND_TOLERANCES * TOL
    room = RoomFrame(np.eye(3), LO, HI, TOL)

    def grow(lo, hi):
        return grow_depth(lo, hi, room, lambda a, b, _box: slab_evidence(rays, a, b, band, band), [], step=STEP,
                          views=views())
    thin_lo = FIT_HI - np.array([0.1, FIT_HI[1], FIT_HI[2] - FIT_LO[2]])
    ext_lo = thin_lo - np.array([furniture.ONE_SIDED_DEPTH - 0.1, 0.0, 0.0])
    glo, ghi, _ = furniture._grown_one_sided(ext_lo, FIT_HI, thin_lo, FIT_HI, grow)
    assert abs(glo[0] - true_lo[0]) <= STEP + TOL, (true_depth, glo)
    np.testing.assert_allclose(ghi, FIT_HI)
    # without it, the extension's depth stands (1 m: 0.7 m too deep for the shallow cabinet)
    monkeypatch.setattr(furniture, "ONE_SIDED_GROW", False)
    olo, _, _ = furniture._grown_one_sided(ext_lo, FIT_HI, thin_lo, FIT_HI, grow)
    assert olo[0] <= ext_lo[0] + 1e-9


def test_one_sided_extension_stands_where_the_growth_finds_nothing():
    calls = []

    def grow(lo, hi):   # no evidence: nothing moves
        calls.append((lo.copy(), hi.copy()))
        return lo, hi, {"grown_m": {}}
    thin_lo, thin_hi = np.array([-0.9, 0.0, -0.5]), np.array([-0.8, 0.9, 0.5])
    ext_lo = np.array([-1.8, 0.0, -0.5])
    glo, ghi, _ = furniture._grown_one_sided(ext_lo, thin_hi, thin_lo, thin_hi, grow)
    np.testing.assert_allclose(calls[0][0], thin_lo)   # grown from the thin box
    np.testing.assert_allclose(glo, ext_lo)            # and the extension kept
    np.testing.assert_allclose(ghi, thin_hi)


@pytest.mark.parametrize("jump", [None, 0.4])
def test_unseen_face_stops_where_the_through_share_jumps(jump, monkeypatch):
    # the back's slabs see through 0.20, 0.25, then 0.70 and 0.90 of the time (family seed 20's
    # +X side: 0.20, 0.22, 0.25 over its top, 0.71 and 0.87 past it): under the unseen stop
    # (0.75) the third slab grows too; with GROW_JUMP the face stops where the share jumps, at
    # the true back
    monkeypatch.setattr(furniture, "GROW_UNSEEN", True)
    monkeypatch.setattr(furniture, "GROW_JUMP", jump)
    shares = [0.20, 0.25, 0.70, 0.90]
    room = RoomFrame(np.eye(3), LO, HI, TOL)

    def evidence(lo, hi, _box):
        if hi[0] > FIT_LO[0] + 1e-9:   # not a slab behind the back (the front and the sides stay)
            return 0, 1
        k = int(round((FIT_LO[0] - lo[0]) / STEP)) - 1
        return 100 - int(100 * shares[k]), int(100 * shares[k])
    lo, _, info = grow_depth(FIT_LO, FIT_HI, room, evidence, [], step=STEP, views=views())
    grown = 2 if jump is not None else 3
    assert lo[0] == pytest.approx(FIT_LO[0] - grown * STEP), info
