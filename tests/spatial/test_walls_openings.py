"""Walls with an opening, placed by the probe-image sweep (geom/face_sweep.py, ninth session, H2).

An analytic box room seen from a small probe grid near its -X wall (lat-long rays cast against
the box, each probe's orientation 0.3 degrees off: tracking noise): the +X wall, 4.3 - 5.5 m from
the probes, is textured and may hold a window onto a view (the far field by direction).

1. A wall the point fit is *sure* of but whose points lie in front of it (issue 15's takes at
   128 px: a window wall's depth-from-focus points 0.2 - 0.3 m inside) is moved out to where the
   probe images agree (``SWEEP_SURE_WALLS``); a wall whose points are right stays.
2. The points of the sweep's planes that the views agree on at no offset are left out of its
   score (``SKIP_DISAGREEING_POINTS``): a window onto a view with fine structure has them.
Both switches are off by default (a net loss on the family with the second: full-size seed 20);
the tests switch them on.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from usdibl.probe.latlong import latlong_directions
from usdibl.spatial.geom import face_sweep
from usdibl.spatial.geom.face_sweep import probe_views, sweep_face
from usdibl.spatial.geometry import PointCloud, fit_geometry

from box_room import box_hit, face_points, face_shading, focal_cloud, soft_checker, world_xmax

#: The true room (world, metres): the +X wall at 4.1 m, 5 m from the probes.
LO = np.array([-2.0, 0.0, -2.2])
HI = np.array([4.1, 2.8, 2.0])
#: Where the points end along +X: the sweep starts 0.5 m inside it.
CLOUD_END_X = 2.0
#: The window in the +X wall (y, z ranges, m): 1.2 x 2.4 m, a quarter of the wall.
WINDOW = ((0.9, 2.1), (-1.2, 1.2))
#: The probes' lat-long width (1.4 degrees a pixel, 12 cm at the wall; the baseline 1.2 m).
WIDTH = 256
#: How close the sweep must put the wall (m).
FOUND_TOL_M = 0.12
#: The +X wall's checker contrast (share of its radiance).
XPOS_DETAIL = 0.6
#: How far in front of the +X wall its biased points lie (m; the takes' 0.21 - 0.31).
BIASED_INSET_M = 0.25
#: The view's mean radiance (the +X wall's is 0.4 - 0.5).
VIEW_LEVEL = 10.0
#: Tracking error of each probe's orientation, degrees (the family's tracking noise: 0.05 - 0.3).
TRACKING_DEG = 0.3


def _far_field(kind: str, d: np.ndarray) -> np.ndarray:
    """Radiance seen through the window in directions ``d`` (N, 3): ``night`` 1e-3 of the wall
    with a horizon gradient; ``view`` 5 - 15 x the wall in stripes 6 degrees apart in azimuth
    (a scene outside: it depends on the direction only)."""
    elev = np.arcsin(np.clip(d[:, 1], -1, 1))
    az = np.arctan2(d[:, 2], d[:, 0])
    if kind == "night":
        return 1e-3 * (0.5 + 0.5 * np.exp(-4 * np.abs(elev)))
    return VIEW_LEVEL * (1.0 + 0.5 * np.sin(az * 60.0) * np.cos(elev * 7.0))


def _wall(face: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The faces' radiance: soft checkers of 1 m on the others; the +X wall is weakly textured
    (a vertical gradient with 5 % checkers of 0.5 m, as the family's wall_xpos)."""
    base = {"xneg": 0.3, "xpos": 0.5, "yneg": 0.2, "ypos": 0.7, "zneg": 0.4, "zpos": 0.35}[face]
    if face != "xpos":
        return soft_checker(base, 1.0, u, v)
    return base * (0.8 + 0.15 * u / HI[1]) * (1.0 - XPOS_DETAIL / 2 + XPOS_DETAIL * (soft_checker(1.0, 0.5, u, v) - 0.4) / 1.2)


def _turned(d: np.ndarray, deg: float, rng: np.random.Generator) -> np.ndarray:
    """Directions ``d`` (N, 3) turned by ``deg`` degrees about a random axis (Rodrigues)."""
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    a = np.radians(deg)
    return d * np.cos(a) + np.cross(k, d) * np.sin(a) + np.outer(d @ k, k) * (1 - np.cos(a))


@functools.lru_cache(maxsize=4)
def _views(window: str | None, turn_deg: float = TRACKING_DEG):
    """The probe views of a 3 x 2 x 3 grid (0.6 m) near the -X wall, +X window onto ``window``;
    each probe's true orientation ``turn_deg`` off the one its directions are recorded in."""
    g = np.stack(np.meshgrid([-1.4, -0.8, -0.2], [1.0, 1.6], [-0.6, 0.0, 0.6], indexing="ij"), -1).reshape(-1, 3)
    d = latlong_directions(WIDTH).reshape(-1, 3).astype(np.float64)
    o = np.repeat(g, len(d), axis=0)
    rng = np.random.default_rng(0)
    dd = np.concatenate([_turned(d, turn_deg, rng) for _ in g])    # where each probe's pixels look
    t, axis = box_hit(o, dd, LO, HI, inside=True)
    hit = o + t[:, None] * dd
    lum = face_shading(hit, axis, dd, _wall)
    if window:
        (y0, y1), (z0, z1) = WINDOW
        w = (axis == 0) & (dd[:, 0] > 0) & (hit[:, 1] > y0) & (hit[:, 1] < y1) & (hit[:, 2] > z0) & (hit[:, 2] < z1)
        lum[w] = _far_field(window, dd[w])
    frame = np.repeat(np.arange(len(g)), len(d))
    return probe_views(o, np.tile(d, (len(g), 1)), np.repeat(lum[:, None], 3, axis=1).astype(np.float32), frame)


def _cloud(xpos: float) -> "PointCloud":
    """Points on the floor, ceiling, -X and +-Z walls up to the focal reach (x <= 2.0 m for the
    floor, ceiling and side walls), and on a +X plane at ``xpos`` (the window wall's biased layer)."""
    rng = np.random.default_rng(0)
    end = np.array([CLOUD_END_X, HI[1], HI[2]])
    pts = face_points(rng, LO, end, ((0, LO[0]), (1, LO[1]), (1, HI[1]), (2, LO[2]), (2, HI[2])), 1500)
    wall = rng.uniform([xpos, 0.1, LO[2] + 0.1], [xpos, HI[1] - 0.1, HI[2] - 0.1], (800, 3))
    return focal_cloud(np.concatenate(pts + [wall]))


def _fit(xpos: float, window: str | None, sure: bool = True):
    keep = face_sweep.SWEEP_SURE_WALLS, face_sweep.SKIP_DISAGREEING_POINTS
    try:
        face_sweep.SWEEP_SURE_WALLS, face_sweep.SKIP_DISAGREEING_POINTS = sure, True
        return fit_geometry(_cloud(xpos), tolerance=0.05, viewpoints=_views(window))
    finally:
        face_sweep.SWEEP_SURE_WALLS, face_sweep.SKIP_DISAGREEING_POINTS = keep


def test_a_sure_wall_in_front_of_the_true_one_is_moved_out_where_the_views_agree():
    inside = HI[0] - BIASED_INSET_M
    g = _fit(inside, None)
    rec = g.stats["room"]["sure_walls"]["xmax"]
    assert rec["action"] == "moved", rec
    assert abs(world_xmax(g) - HI[0]) < FOUND_TOL_M, world_xmax(g)
    old = _fit(inside, None, sure=False)       # without the rule the biased plane is the wall
    assert abs(world_xmax(old) - inside) < 0.03
    assert "sure_walls" not in old.stats["room"]


def test_a_sure_wall_where_it_is_stays():
    g = _fit(HI[0], None)
    assert abs(world_xmax(g) - HI[0]) < 0.03
    assert g.stats["room"]["sure_walls"]["xmax"]["action"] != "moved"


@pytest.mark.xfail(strict=True, reason="a window's outline still pulls the sweep in front of a textured wall: "
                   "0.25 m at 256 px (the outline's disagreement covers fewer plane points nearer the views); "
                   "docs/spatial_family.md, ninth session, H2")
def test_a_sure_wall_with_a_window_in_front_of_the_true_one_is_moved_out():
    g = _fit(HI[0] - BIASED_INSET_M, "view")
    assert abs(world_xmax(g) - HI[0]) < FOUND_TOL_M, world_xmax(g)


def test_the_points_no_view_agrees_on_are_left_out_of_the_sweep():
    """Points whose spread is over AGREE_MAX at every offset are left out; when too few agree
    anywhere (under MIN_AGREEING_SHARE) every point is kept."""
    n_off, n_pts = 5, 10
    n = np.full((n_off, n_pts), 8)
    dev = np.full((n_off, n_pts), 0.3 * 7)                     # spread 0.3 everywhere...
    dev[2, :6] = 0.001 * 7                                     # ...but 6 points agree at one offset
    keep = face_sweep.agreeing_points(dev, n, 1)
    assert keep.tolist() == [True] * 6 + [False] * 4
    n[:, 9] = 2                                                # a point too few views see: never judged
    assert face_sweep.agreeing_points(dev, n, 1)[:6].all()
    dev[2, 1:6] = 0.3 * 7                                      # 1 of 10 agrees: under the share, all kept
    assert face_sweep.agreeing_points(dev, n, 1) is None
    # and the sweep uses it: the window's points are left out of the score (its record says so)
    lo, hi = LO.copy(), HI.copy()
    hi[0] = HI[0] - BIASED_INSET_M
    keep = face_sweep.SKIP_DISAGREEING_POINTS
    try:
        face_sweep.SKIP_DISAGREEING_POINTS = True
        res = sweep_face(_views("view"), np.eye(3), lo, hi, 0, 1, hi[0] - 0.5, hi[0] + 1.5)
        plain = sweep_face(_views(None), np.eye(3), lo, hi, 0, 1, hi[0] - 0.5, hi[0] + 1.5)
    finally:
        face_sweep.SKIP_DISAGREEING_POINTS = keep
    assert res["agreeing_share"] < 0.95
    assert plain["agreeing_share"] == 1.0 and abs(plain["offset"] - HI[0]) < FOUND_TOL_M


def test_a_dark_window_no_longer_pulls_the_wall_in():
    """tests/spatial/test_face_sweep.py's room (128 px, a 2.4 m^2 black pane in a textured +X wall
    5 m from the probes): with every point scored the pane's outline pulls the wall 0.15 m in;
    with the points no view agrees on left out it is found within FOUND_TOL_M."""
    from test_face_sweep import CLOUD_END_X as END, HI as FS_HI, LO as FS_LO, _rays

    lo, hi = FS_LO.copy(), FS_HI.copy()
    hi[0] = END
    out = {}
    for skip in (False, True):
        keep = face_sweep.SKIP_DISAGREEING_POINTS
        try:
            face_sweep.SKIP_DISAGREEING_POINTS = skip
            out[skip] = sweep_face(probe_views(*_rays(dark_window=True)), np.eye(3), lo, hi, 0, 1, END - 0.5, 9.0)
        finally:
            face_sweep.SKIP_DISAGREEING_POINTS = keep
    assert out[True]["found"] and abs(out[True]["offset"] - FS_HI[0]) < FOUND_TOL_M, out[True]["offset"]
    assert out[True]["agreeing_share"] < 1.0
    assert FS_HI[0] - out[False]["offset"] > FOUND_TOL_M      # every point scored: pulled in
