"""Stereo clusters of neighbouring furniture of different heights (geom/furniture.py).

Two cabinets 12 cm apart, 0.65 m and 1.15 m tall (the family's seed 8: a 0.69 m and a 1.15 m
cabinet, one stereo cluster over both): the convex hull of their stereo points fills the space
above the lower one, where the family puts a test point 0.3 m above each box. The cluster is
split into pieces of one height (:func:`height_pieces`): each piece's top is its cabinet's.
An analytic room seen by a lat-long probe grid (as tests/spatial/test_stereo.py), lat-long rays
cast against the room and the cabinets, each face a procedural texture.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial import ConvexHull

import usdibl.spatial.geom.furniture as furniture_mod
import usdibl.spatial.geom.stereo as stereo_mod
from usdibl.probe.latlong import latlong_directions
from usdibl.spatial.geom.face_sweep import probe_views
from usdibl.spatial.geom.furniture import height_pieces
from usdibl.spatial.geometry import PointCloud, fit_geometry

from box_room import box_hit, face_points, focal_cloud, soft_checker

LO = np.array([-2.5, 0.0, -2.5])
HI = np.array([2.5, 2.8, 2.5])
#: The low cabinet and the high one behind it (world, metres; 12 cm apart, as the family's seed 8:
#: the high one's front seen above and beside the low one, no one box explains both).
LOW = (np.array([0.3, 0.0, -1.4]), np.array([1.1, 0.65, -1.0]))
HIGH = (np.array([0.6, 0.0, -2.3]), np.array([1.5, 1.15, -1.52]))
#: The probes: 3 x 2 x 3 at 0.7 m, one layer below both tops' level and one above.
GRID = np.stack(np.meshgrid([-1.0, -0.3, 0.4], [0.6, 1.6], [-0.3, 0.4, 1.1], indexing="ij"), -1).reshape(-1, 3)
WIDTH = 128
#: The family's furniture test point: 0.3 m above the top's centre.
ABOVE_M = 0.3
#: A piece's top within this of its cabinet's, metres (the stereo points' 90th percentile from
#: the true furniture: 9 - 14 cm on the family).
TOP_TOL_M = 0.15


def _texture(name: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    base = {"xneg": 0.3, "xpos": 0.5, "yneg": 0.2, "ypos": 0.7, "zneg": 0.4, "zpos": 0.35,
            "top": 1.2, "side": 0.15}[name]
    return soft_checker(base, 0.35 if name in ("top", "side") else 1.0, u, v)


@functools.lru_cache(maxsize=1)
def _views():
    d = latlong_directions(WIDTH).reshape(-1, 3).astype(np.float64)
    o, dd = np.repeat(GRID, len(d), axis=0), np.tile(d, (len(GRID), 1))
    t, axis = box_hit(o, dd, LO, HI, True)
    on_cab = np.zeros(len(o), bool)
    for lo, hi in (LOW, HIGH):
        tc, ac = box_hit(o, dd, lo, hi, False)
        near = tc < t
        t, axis, on_cab = np.where(near, tc, t), np.where(near, ac, axis), on_cab | near
    p = o + t[:, None] * dd
    lum = np.zeros(len(o))
    for a in range(3):
        u, v = p[:, [k for k in range(3) if k != a]].T
        for sign, name in ((1, "pos"), (-1, "neg")):
            m = (axis == a) & (np.sign(dd[:, a]) == sign)
            room = m & ~on_cab
            lum[room] = _texture(f"{'xyz'[a]}{name}", u[room], v[room])
            cab = m & on_cab
            lum[cab] = _texture("top" if (a == 1 and sign < 0) else "side", u[cab], v[cab])
    rad = np.repeat(lum[:, None], 3, axis=1).astype(np.float32)
    return probe_views(o, dd, rad, np.repeat(np.arange(len(GRID)), len(d)), frame_positions=GRID)


def _room_cloud() -> PointCloud:
    """Depth-from-focus points on the room's faces only (none on the cabinets)."""
    rng = np.random.default_rng(0)
    faces = ((0, LO[0]), (0, HI[0]), (1, LO[1]), (1, HI[1]), (2, LO[2]), (2, HI[2]))
    p = np.concatenate(face_points(rng, LO, HI, faces, 1200))
    for lo, hi in (LOW, HIGH):
        p = p[~np.all((p >= lo - 0.01) & (p <= hi + 0.01), axis=1)]
    return focal_cloud(p, 0.5)


def _top_over(g, lo: np.ndarray, hi: np.ndarray, margin: float = 0.05) -> float:
    """The highest fitted furniture surface over a footprint [lo, hi] (x, z; shrunk by
    ``margin``): vertical lines every 5 cm met with each box and hull (world y; -inf: none)."""
    xs, zs = np.meshgrid(np.arange(lo[0] + margin, hi[0] - margin, 0.05), np.arange(lo[2] + margin, hi[2] - margin, 0.05))
    best = -np.inf
    r = np.asarray(g.world_from_room)
    for m in g.meshes:
        if m.kind == "box":
            corners = np.array([m.stats["lo_room"], m.stats["hi_room"]]) @ r.T
            blo, bhi = corners.min(axis=0), corners.max(axis=0)
            over = (xs >= blo[0]) & (xs <= bhi[0]) & (zs >= blo[2]) & (zs <= bhi[2])
            best = max(best, float(bhi[1])) if over.any() else best
        elif m.kind == "remainder":
            eq = ConvexHull(np.asarray(m.points, float)).equations      # a . x + b <= 0 inside
            rhs = -(eq[:, 0, None] * xs.ravel() + eq[:, 2, None] * zs.ravel() + eq[:, 3, None])
            with np.errstate(divide="ignore", invalid="ignore"):
                up = np.where(eq[:, 1, None] > 1e-9, rhs / eq[:, 1, None], np.inf).min(axis=0)
                down = np.where(eq[:, 1, None] < -1e-9, rhs / eq[:, 1, None], -np.inf).max(axis=0)
            met = (down <= up) & np.all(np.where(np.abs(eq[:, 1, None]) <= 1e-9, rhs >= 0, True), axis=0)
            best = max(best, float(up[met].max())) if met.any() else best
    return best


def _seen_points(rng: np.random.Generator, per_m2: float = 400.0, noise: float = 0.03) -> np.ndarray:
    """Stereo points as the probes find them (tops, fronts facing +z, -x sides; the high
    cabinet's where the low one does not hide it), with Gaussian noise (m)."""
    pts = []
    for lo, hi, hidden in ((*LOW, None), (*HIGH, LOW)):
        for axis, val in ((1, hi[1]), (2, hi[2]), (0, lo[0])):
            span = np.prod([hi[k] - lo[k] for k in range(3) if k != axis])
            p = rng.uniform(lo, hi, (int(per_m2 * span), 3))
            p[:, axis] = val
            if hidden is not None:   # behind the low cabinet, seen from the probes in front
                p = p[~((p[:, 1] < hidden[1][1]) & (p[:, 0] > hidden[0][0]) & (p[:, 0] < hidden[1][0]))]
            pts.append(p)
    p = np.concatenate(pts)
    return p + rng.normal(0.0, noise, p.shape)


@pytest.fixture(scope="module")
def fits():
    """fit_geometry with the probe images, the stereo points those the probes see on the two
    cabinets (the stereo sweep itself is tests/spatial/test_stereo.py's): without the split and
    with it."""
    pts = _seen_points(np.random.default_rng(2))
    orig, default = stereo_mod.stereo_points, furniture_mod.STEREO_SPLIT
    stereo_mod.stereo_points = lambda *a, **k: (pts, np.zeros(len(pts)), {"points": len(pts)})
    try:
        cloud, out = _room_cloud(), {}
        for split in (False, True):
            furniture_mod.STEREO_SPLIT = split
            out[split] = fit_geometry(cloud, viewpoints=_views())
    finally:
        stereo_mod.stereo_points = orig
        furniture_mod.STEREO_SPLIT = default
    return out


def test_the_furniture_over_the_low_cabinet_tops_out_at_its_top(fits):
    # one stereo cluster over both cabinets: its hull reaches over the low one towards the high
    # one's height (the case this test is for)
    assert _top_over(fits[False], *LOW) - LOW[1][1] > 2 * TOP_TOL_M, _top_over(fits[False], *LOW)
    # split by height: the piece over the low cabinet ends at its top
    assert abs(_top_over(fits[True], *LOW) - LOW[1][1]) <= TOP_TOL_M, _top_over(fits[True], *LOW)
    assert fits[True].stats["stereo"]["pieces"] == 2
    # the two pieces name the cluster they were cut from (dropped together: test_furniture_sight)
    groups = [m.stats.get(furniture_mod.PIECE_OF_STAT) for m in fits[True].meshes if m.kind in ("box", "remainder")]
    assert len(groups) == 2 and groups[0] is not None and groups[0] == groups[1], groups
    assert all(furniture_mod.PIECE_OF_STAT not in m.stats for m in fits[False].meshes)


def test_the_high_cabinet_keeps_its_top(fits):
    assert abs(_top_over(fits[True], *HIGH) - HIGH[1][1]) <= TOP_TOL_M, _top_over(fits[True], *HIGH)


def _box_surface_points(lo, hi, n, rng, noise):
    """Points on a box's top and four sides (no bottom), with Gaussian noise (m)."""
    pts = []
    for axis, val in ((1, hi[1]), (0, lo[0]), (0, hi[0]), (2, lo[2]), (2, hi[2])):
        p = rng.uniform(lo, hi, (n, 3))
        p[:, axis] = val
        pts.append(p)
    return np.concatenate(pts) + rng.normal(0, noise, (5 * n, 3))


def test_height_pieces_split_two_heights_and_keep_one_box_whole():
    rng = np.random.default_rng(1)
    low = _box_surface_points(*LOW, 120, rng, 0.03)
    high = _box_surface_points(*HIGH, 120, rng, 0.03)
    both = np.vstack([low, high])
    pieces = height_pieces(both, 0.15, 0.2, 30)
    assert len(pieces) == 2, [len(x) for x in pieces]
    for x in pieces:   # each piece is (nearly all) one cabinet's
        share_low = np.mean(x < len(low))
        assert share_low >= 0.9 or share_low <= 0.1, share_low
    assert len(height_pieces(high, 0.15, 0.2, 30)) == 1   # one box: its sides' columns top out at its top
