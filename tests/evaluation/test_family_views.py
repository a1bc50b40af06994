"""What the capture positions could tell the stage about a test point
(usdibl.evaluation.family.point_views): window directions no probe sees, and surfaces whose
probe samples carry an occluder the model lacks."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.evaluation.family import point_views
from usdibl_samples.room import move_box


def test_window_directions_no_probe_sees(sample_member):
    """By the sample room's window (x = 3, 1.5 m wide): from 0.5 m in front of it the point sees
    the far field over much of its sphere; a probe at the room's centre sees through the window
    only in a narrow cone of those directions, a probe at the point itself in all of them."""
    d, room, truth = sample_member
    p = np.array([truth["test_points"]["by_window"]["position"]])
    centre = np.array([[0.0, 1.5, 0.0]])
    far = point_views(room, d / "truth.usda", p, centre)[0]
    here = point_views(room, d / "truth.usda", p, p)[0]
    # the window from 0.5 m: most of a hemisphere's 0.5; from 3 m it subtends about 0.2 sr
    assert 0.2 <= far["window_unseen_share"] <= 0.5, far
    assert here["window_unseen_share"] == 0.0 and here["painted_share"] < 0.01, here


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Slab test: does the segment a -> b (N, 3) cross the box [lo, hi]?"""
    v = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - a) / v, (hi - a) / v
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= 1.0 - 1e-6)


def test_a_missing_occluder_paints_the_surfaces_behind_it(sample_member):
    """The truth's cabinet moved into the room (x 0 - 1, z 0.9 - 1.5, 1.1 m high), the model's
    left where it was: a probe low in front of it (z = -0.5) sees the floor and wall_zpos behind
    it only in the model, so its samples there are the cabinet's. From 1.8 m over that floor the
    painted share is the solid angle of those surface points (a slab test against the moved box,
    independent of the renderer); with the true room, or a probe at the point, (nearly) none."""
    from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
    from usdibl_samples.room import HIT_SURFACE

    d, room, truth = sample_member
    moved = move_box(room, "cabinet", np.array([0.5, 0.55, 1.2]))
    q = np.array([0.5, 0.5, -0.5])
    p = np.array([0.5, 1.8, 2.0])
    painted = point_views(moved, d / "truth.usda", p[None], q[None])[0]["painted_share"]
    dirs = latlong_directions(64, 32, np.float64).reshape(-1, 3)
    sa = np.broadcast_to(latlong_solid_angles(64, 32).reshape(32, -1), (32, 64)).reshape(-1)
    ht, hm = moved.trace(p[None], dirs), room.trace(p[None], dirs)
    x = p + dirs * ht.distance[:, None]
    cab, old = moved.box("cabinet"), room.box("cabinet")
    q_n = np.repeat(q[None], len(x), axis=0)
    expect = ((ht.kind == HIT_SURFACE) & (np.abs(ht.distance - hm.distance) < 0.1)
              & _segment_hits_box(q_n, x, cab.lo, cab.hi) & ~_segment_hits_box(q_n, x, old.lo, old.hi))
    expected = float(sa[expect].sum() / sa.sum())
    assert expected > 0.1 and painted == pytest.approx(expected, abs=0.01), (painted, expected)
    assert point_views(room, d / "truth.usda", p[None], q[None])[0]["painted_share"] < 0.002
    assert point_views(moved, d / "truth.usda", p[None], p[None])[0]["painted_share"] < 0.005


def test_a_point_whose_model_agrees_nowhere_has_nothing_painted(sample_member, tmp_path):
    """A model whose only surface is a small quad far outside the room: no direction from the
    point meets the truth's surface in it, so nothing can be painted (0.0) and the window share
    is still the truth's (was a ValueError from the truth's ray caster on zero rays: full-size
    family seed 16, a point outside its fitted room)."""
    from pxr import Usd, UsdGeom

    d, room, truth = sample_member
    path = tmp_path / "far_quad.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    quad = UsdGeom.Mesh.Define(stage, "/World/far_quad")
    quad.CreatePointsAttr([(100.0, 0.0, 0.0), (101.0, 0.0, 0.0), (101.0, 1.0, 0.0), (100.0, 1.0, 0.0)])
    quad.CreateFaceVertexCountsAttr([4])
    quad.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    p = np.array([truth["test_points"]["by_window"]["position"]])
    got = point_views(room, path, p, np.array([[0.0, 1.5, 0.0]]))[0]
    assert got["painted_share"] == 0.0
    assert got["window_unseen_share"] == pytest.approx(
        point_views(room, d / "truth.usda", p, np.array([[0.0, 1.5, 0.0]]))[0]["window_unseen_share"])
