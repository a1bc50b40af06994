"""Room faces beyond the focal grid: the plane sweep on the probe images (geom/face_sweep.py).

An analytic box room seen from a small probe grid (lat-long rays cast against the box, each
wall's radiance a procedural texture): a wall 5 m from the probes, where no point of the cloud
reaches, is found where it is; a textureless wall is never guessed (the side stays unsure).
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from usdibl.probe.latlong import latlong_directions
from usdibl.spatial.geom.face_sweep import MIN_CONTRAST, probe_views, sweep_face
from usdibl.spatial.geometry import PointCloud, fit_geometry

from box_room import face_points, face_shading, focal_cloud, world_xmax

#: The true room (world, metres): the far +X wall at 4.1 m, 5 m from the probes.
LO = np.array([-2.0, 0.0, -2.2])
HI = np.array([4.1, 2.8, 2.0])
#: Where the cloud's points end along +X (the focal grid's edge in the family's seed 16).
CLOUD_END_X = 2.0
#: The walls' checker period, metres (the family's wall patterns have 0.6 - 1.5 m).
PERIOD_M = 1.0
#: How close the sweep must put the far wall, metres: the lat-long width is 128 (2.8 degrees a
#: pixel, 25 cm at the wall; the probes' baseline is 1.2 m).
FOUND_TOL_M = 0.12


#: A window onto a dark night in the +X wall (in-plane y, z ranges, m): 1e-6 of the wall...
DARK_WINDOW = ((1.0, 2.2), (-1.0, 1.0))
#: ...moves the found wall at most this far (m; measured 0.15 m in at 128 px: its clipped edge).
DARK_WINDOW_TOL_M = 0.2


def _texture(face: str, u: np.ndarray, v: np.ndarray, flat_xpos: bool, dark_window: bool = False) -> np.ndarray:
    """Radiance (nits) on a face at in-plane coordinates u, v (m): soft checkers of PERIOD_M, a
    different brightness per face; the +X wall constant when ``flat_xpos``; with ``dark_window``
    the +X wall has :data:`DARK_WINDOW`, a black pane."""
    base = {"xneg": 0.3, "xpos": 0.5, "yneg": 0.2, "ypos": 0.7, "zneg": 0.4, "zpos": 0.35}[face]
    if face == "xpos" and flat_xpos:
        return np.full(u.shape, base)
    w = 0.5 * (1 + np.tanh(3 * np.sin(2 * np.pi * u / PERIOD_M) * np.sin(2 * np.pi * v / PERIOD_M)))
    out = base * (0.4 + 1.2 * w)
    if face == "xpos" and dark_window:
        (y0, y1), (z0, z1) = DARK_WINDOW
        out = np.where((u > y0) & (u < y1) & (v > z0) & (v < z1), 1e-6 * base, out)
    return out


@functools.lru_cache(maxsize=2)
def _rays(flat_xpos: bool = False, width: int = 128, dark_window: bool = False):
    """Samples of a 3 x 2 x 3 probe grid (0.6 m) near the -X wall, cast against the box."""
    g = np.stack(np.meshgrid([-1.4, -0.8, -0.2], [1.0, 1.6], [-0.6, 0.0, 0.6], indexing="ij"), -1).reshape(-1, 3)
    d = latlong_directions(width).reshape(-1, 3).astype(np.float64)
    o = np.repeat(g, len(d), axis=0)
    dd = np.tile(d, (len(g), 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(dd > 0, (HI - o) / dd, np.inf)
        t_lo = np.where(dd < 0, (LO - o) / dd, np.inf)
    t = np.minimum(t_hi, t_lo)
    axis = np.argmin(t, axis=1)
    tt = t[np.arange(len(t)), axis]
    hit = o + tt[:, None] * dd
    lum = face_shading(hit, axis, dd, lambda f, u, v: _texture(f, u, v, flat_xpos, dark_window))
    frame = np.repeat(np.arange(len(g)), len(d))
    return o, dd, np.repeat(lum[:, None], 3, axis=1).astype(np.float32), frame


def _cloud(rng) -> PointCloud:
    """Points on the floor, ceiling and walls the focal grid holds: nothing beyond x = 2.0."""
    pts = face_points(rng, LO, np.array([CLOUD_END_X, HI[1], HI[2]]),
                      ((0, LO[0]), (1, LO[1]), (1, HI[1]), (2, LO[2]), (2, HI[2])), 1500)
    p = np.concatenate(pts)
    return focal_cloud(p)


@pytest.mark.parametrize("flat", [False, True])
def test_the_sweep_finds_a_textured_wall_and_no_minimum_on_a_flat_one(flat):
    views = probe_views(*_rays(flat_xpos=flat))
    assert len(views) == 18 and views.width == 128
    lo, hi = LO.copy(), HI.copy()
    hi[0] = CLOUD_END_X
    res = sweep_face(views, np.eye(3), lo, hi, 0, 1, CLOUD_END_X - 0.5, 9.0)
    if flat:
        assert not res["found"] and res["why"]
    else:
        assert res["found"], res.get("why")
        assert abs(res["offset"] - HI[0]) < FOUND_TOL_M
        assert res["contrast"] >= MIN_CONTRAST


def test_fit_places_a_wall_beyond_the_cloud_and_flags_a_textureless_one():
    rng = np.random.default_rng(0)
    cloud = _cloud(rng)
    plain = fit_geometry(cloud, tolerance=0.05, viewpoints=probe_views(*_rays()).positions)
    assert abs(world_xmax(plain) - CLOUD_END_X) < 0.05           # without images: the points' end...
    assert any("max" in u for u in plain.stats["room"]["unsure"])  # ...said
    g = fit_geometry(cloud, tolerance=0.05, viewpoints=probe_views(*_rays()))
    assert abs(world_xmax(g) - HI[0]) < FOUND_TOL_M
    assert not g.stats["room"]["unsure"]
    moved = [v for v in g.stats["room"]["beyond_grid"].values() if v["action"] == "moved"]
    assert len(moved) == 1
    flat = fit_geometry(cloud, tolerance=0.05, viewpoints=probe_views(*_rays(flat_xpos=True)))
    assert abs(world_xmax(flat) - CLOUD_END_X) < 0.05
    assert any("probe-image sweep" in u for u in flat.stats["room"]["unsure"])


def test_probe_views_merge_frames_at_one_position_and_cap_a_moving_probe():
    from usdibl.spatial.geom.face_sweep import MAX_VIEWS

    rng = np.random.default_rng(1)
    d = rng.normal(size=(400, 3))
    # two frames at one position are one view, with the mean of their log luminance per texel
    o = np.zeros((800, 3))
    rad = np.concatenate([np.full((400, 3), 1.0), np.full((400, 3), np.e ** 2)]).astype(np.float32)
    v = probe_views(o, np.concatenate([d, d]), rad, np.repeat([0, 1], 400))
    assert len(v) == 1
    assert np.allclose(v.log_lum[np.isfinite(v.log_lum)], 1.0, atol=1e-5)
    # a probe that moves through 70 positions: MAX_VIEWS of them, evenly chosen
    o = np.repeat(np.linspace(0, 7, 70)[:, None] * [1.0, 0.0, 0.0], 400, axis=0)
    v = probe_views(o, np.tile(d, (70, 1)), np.ones((28000, 3), np.float32), np.repeat(np.arange(70), 400))
    assert len(v) == MAX_VIEWS and v.positions[0, 0] == 0.0 and v.positions[-1, 0] == 7.0


def test_the_first_clear_minimum_outward_not_the_lowest():
    """A periodic texture agrees again further out (family seed 19's checker floor, 4.9 m below
    itself, 0.041 against the floor's 0.043): the first clear minimum is the face."""
    from usdibl.spatial.geom.face_sweep import first_clear_minimum

    offs = np.arange(0.0, 8.0, 0.1)
    scores = 0.25 - 0.21 * np.exp(-((offs - 1.0) / 0.15) ** 2) - 0.215 * np.exp(-((offs - 5.9) / 0.6) ** 2)
    k, c = first_clear_minimum(offs, scores)
    assert abs(offs[k] - 1.0) < 1e-9 and c >= MIN_CONTRAST
    # a flat, noisy curve (a textureless wall beyond the grid) has no clear minimum
    flat = 0.001 + 1e-4 * np.random.default_rng(0).standard_normal(len(offs))
    assert first_clear_minimum(offs, flat)[1] < MIN_CONTRAST


def test_outliers_beyond_the_wall_do_not_hide_it():
    """Depth-from-focus outliers end the points beyond the true wall (the test take's ceiling at
    4.55 m, true 3.0): the outward sweep finds nothing there, the inward pass finds the wall."""
    rng = np.random.default_rng(2)
    cloud = _cloud(rng)
    out = rng.uniform([5.0, 0.5, -1.5], [6.5, 2.3, 1.5], (150, 3))   # 2 % of the points
    p = np.concatenate([cloud.points, out])
    cloud = focal_cloud(p)
    plain = fit_geometry(cloud, tolerance=0.05, viewpoints=probe_views(*_rays()).positions)
    assert world_xmax(plain) > 5.0                               # the outliers' end, flagged
    g = fit_geometry(cloud, tolerance=0.05, viewpoints=probe_views(*_rays()))
    assert abs(world_xmax(g) - HI[0]) < FOUND_TOL_M
    assert any(v.get("inner_pass") for v in g.stats["room"]["beyond_grid"].values())


def test_a_dark_window_pulls_the_wall_in_at_most_a_little():
    """The +X wall, 5 m from the probes, with a window onto a dark night (DARK_WINDOW, 2.4 m^2, 20 %
    of the wall): the sweep still finds the wall, within DARK_WINDOW_TOL_M (the pane's clipped edge
    pulls the minimum 0.15 m in at 128 px); with the dark samples unseen in the maps
    (DARK_UNSEEN_FRACTION 0.01, off by default: on the family the pane's edge is what places a
    weakly textured wall) within FOUND_TOL_M, as without the window."""
    from usdibl.spatial.geom import face_sweep

    lo, hi = LO.copy(), HI.copy()
    hi[0] = CLOUD_END_X
    res = sweep_face(probe_views(*_rays(dark_window=True)), np.eye(3), lo, hi, 0, 1, CLOUD_END_X - 0.5, 9.0)
    assert res["found"], res.get("why")
    assert abs(res["offset"] - HI[0]) < DARK_WINDOW_TOL_M
    keep = face_sweep.DARK_UNSEEN_FRACTION
    try:
        face_sweep.DARK_UNSEEN_FRACTION = 0.01
        unseen = sweep_face(probe_views(*_rays(dark_window=True)), np.eye(3), lo, hi, 0, 1, CLOUD_END_X - 0.5, 9.0)
    finally:
        face_sweep.DARK_UNSEEN_FRACTION = keep
    assert unseen["found"] and abs(unseen["offset"] - HI[0]) < FOUND_TOL_M
    assert abs(unseen["offset"] - HI[0]) < abs(res["offset"] - HI[0])
