"""A furniture side is not the room's wall (geom/room_faces.py, :func:`furniture_side`).

The family's worst test points (full sizes, seeds 16, 20, 15 and 19: 16 points 56 - 99 % off) lay
outside a room whose +X (or +Z) face was the near side of a table, 2 - 4 m inside the true
wall: the wall itself had no depth-from-focus point (beyond the focal reach), so the table's
side was the outermost visible plane of its side, and *sure*. Here an analytic room: its +X
wall, 5 m from the probes, has no point; a table's side 3.3 m in front of it has 300; the floor
and ceiling run on past the table to where the cloud ends. The table's side must not be the
wall: the side is left to the probe-image sweep, which finds the true wall. A true wall whose
points are all low (a window above them: family seed 12's -Z wall at quick sizes, 0.34 of the
height) stays where it is: the floor and ceiling end there.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from usdibl.probe.latlong import latlong_directions
from usdibl.spatial.geom import room_faces
from usdibl.spatial.geom.face_sweep import probe_views
from usdibl.spatial.geometry import PointCloud, fit_geometry

from box_room import face_points, face_shading, focal_cloud, world_xmax

#: The true room (world, metres): the +X wall at 4.1 m, 4.3 - 5.5 m from the probes.
LO = np.array([-2.0, 0.0, -2.2])
HI = np.array([4.1, 2.8, 2.0])
#: Where the cloud's floor and ceiling points end along +X (the focal reach).
CLOUD_END_X = 2.0
#: The table's near side (x, m) and its extent: 1.0 m high (0.36 of the room), 1.2 m wide.
TABLE_X = 0.8
TABLE_TOP = 1.0
TABLE_Z = (-0.6, 0.6)
#: How close the wall must be found (m): the sweep's tolerance at 128 px (tests/spatial/test_face_sweep.py).
FOUND_TOL_M = 0.12


def _texture(face: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Soft checkers of 1 m, a different brightness per face (nits)."""
    base = {"xneg": 0.3, "xpos": 0.5, "yneg": 0.2, "ypos": 0.7, "zneg": 0.4, "zpos": 0.35}[face]
    w = 0.5 * (1 + np.tanh(3 * np.sin(2 * np.pi * u) * np.sin(2 * np.pi * v)))
    return base * (0.4 + 1.2 * w)


@functools.lru_cache(maxsize=1)
def _views():
    """Direction maps of a 3 x 2 x 3 probe grid (0.6 m) near the -X wall (lat-long 128), cast
    against the box (the table left out of the images: it hides a small part of the wall)."""
    g = np.stack(np.meshgrid([-1.4, -0.8, -0.2], [1.0, 1.6], [-0.6, 0.0, 0.6], indexing="ij"), -1).reshape(-1, 3)
    d = latlong_directions(128).reshape(-1, 3).astype(np.float64)
    o = np.repeat(g, len(d), axis=0)
    dd = np.tile(d, (len(g), 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.minimum(np.where(dd > 0, (HI - o) / dd, np.inf), np.where(dd < 0, (LO - o) / dd, np.inf))
    axis = np.argmin(t, axis=1)
    hit = o + t[np.arange(len(t)), axis][:, None] * dd
    lum = face_shading(hit, axis, dd, _texture)
    return probe_views(o, dd, np.repeat(lum[:, None], 3, axis=1).astype(np.float32), np.repeat(np.arange(len(g)), len(d)))


def _cloud(rng, *, table: bool = True, low_wall: bool = False, inner_x: float | None = None) -> PointCloud:
    """Floor, ceiling, -X and z walls up to CLOUD_END_X; the table's near side and top; with
    ``low_wall`` the +X wall moved to CLOUD_END_X with points only in its lowest 0.3 of the height."""
    end = CLOUD_END_X
    pts = face_points(rng, LO, np.array([end, HI[1], HI[2]]),
                      ((0, LO[0]), (1, LO[1]), (1, HI[1]), (2, LO[2]), (2, HI[2])), 1500)
    if table:
        side = rng.uniform([TABLE_X, 0.0, TABLE_Z[0]], [TABLE_X, TABLE_TOP, TABLE_Z[1]], (300, 3))
        top = rng.uniform([TABLE_X, TABLE_TOP, TABLE_Z[0]], [TABLE_X + 0.8, TABLE_TOP, TABLE_Z[1]], (200, 3))
        pts += [side, top]
    if low_wall:
        pts.append(rng.uniform([end, 0.0, LO[2]], [end, 0.3 * HI[1], HI[2]], (400, 3)))
    if inner_x is not None:   # a wall-high plane inside the room (family seeds 1, 19 at full size)
        pts.append(rng.uniform([inner_x, 0.0, -1.0], [inner_x, HI[1], 1.0], (600, 3)))
    p = np.concatenate(pts)
    return focal_cloud(p)


def test_a_table_side_is_not_the_wall_and_the_sweep_finds_the_wall(monkeypatch):
    cloud = _cloud(np.random.default_rng(0))
    g = fit_geometry(cloud, tolerance=0.05, viewpoints=_views())
    ev = g.stats["room"]["face_evidence"]["xmax"]
    assert ev["chosen"] is None and "furniture side" in ev["tried"][0]["rejected"]
    assert ev["tried"][0]["height_share"] < room_faces.MIN_HEIGHT_SHARE
    assert abs(world_xmax(g) - HI[0]) < FOUND_TOL_M                 # the sweep's wall, not the table
    assert g.stats["room"]["beyond_grid"]["xmax"]["action"] == "moved"
    # without the rule the table's side is the room's sure +X face, 3.3 m inside the wall
    monkeypatch.setattr(room_faces, "MIN_HEIGHT_SHARE", 0.0)
    monkeypatch.setattr(room_faces, "BEYOND_ALONE_SHARE", np.inf)
    old = fit_geometry(cloud, tolerance=0.05, viewpoints=_views().positions)
    assert abs(world_xmax(old) - TABLE_X) < 0.05
    assert not any(u.startswith("xmax") for u in old.stats["room"]["unsure"])


@pytest.mark.parametrize("table", [False, True])
def test_a_true_wall_with_low_points_stays(table):
    """A true +X wall whose points span 0.3 of the height (a window above them) ends the floor
    and the ceiling: it is the face, with or without a table in front of it."""
    cloud = _cloud(np.random.default_rng(1), table=table, low_wall=True)
    g = fit_geometry(cloud, tolerance=0.05, viewpoints=_views().positions)
    ev = g.stats["room"]["face_evidence"]["xmax"]
    assert ev["chosen"] is not None and abs(world_xmax(g) - CLOUD_END_X) < 0.05
    assert ev["tried"][0]["height_share"] < room_faces.MIN_HEIGHT_SHARE      # low, yet kept: nothing beyond
    assert ev["tried"][0]["beyond_share"] < room_faces.BEYOND_SHARE


def test_a_wall_high_plane_the_floor_runs_past_is_not_the_wall(monkeypatch):
    """A plane over the room's whole height 2.6 m inside the +X wall (600 points, as the inner +X
    planes full-size seeds 1 and 19 chose, 0.35 - 0.53 m inside theirs), the floor and ceiling
    running on past it to CLOUD_END_X: high, so not a furniture side, but the room goes on beyond
    it (BEYOND_ALONE_SHARE), so it is not the face; the probe-image sweep finds the wall. With the
    rule off it is the sure +X face."""
    monkeypatch.setattr(room_faces, "BEYOND_ALONE_SHARE", room_faces.BEYOND_ALONE_SHARE_MEASURED)   # off by default
    cloud = _cloud(np.random.default_rng(2), table=False, inner_x=1.5)
    g = fit_geometry(cloud, tolerance=0.05, viewpoints=_views())
    ev = g.stats["room"]["face_evidence"]["xmax"]
    inner = [t for t in ev["tried"] if abs(t["offset"] - 1.5) < 0.05]
    assert inner and inner[0]["height_share"] > room_faces.MIN_HEIGHT_SHARE and "inside the room" in inner[0]["rejected"]
    assert "occluder" not in inner[0]                                 # no furniture box: the sweep sees past it
    assert abs(world_xmax(g) - HI[0]) < FOUND_TOL_M
    monkeypatch.setattr(room_faces, "BEYOND_ALONE_SHARE", np.inf)
    old = fit_geometry(cloud, tolerance=0.05, viewpoints=_views().positions)
    assert abs(world_xmax(old) - 1.5) < 0.05
