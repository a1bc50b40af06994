"""What the model's geometry looks like from a test point (usdibl.evaluation.family.point_geometry):
the truth's own USD against its oracle, a point outside the room, and furniture moved."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.evaluation.family import MISMATCH_SHARE, OUTSIDE_SHARE, point_cause, point_geometry
from usdibl_samples import room_family as rf
from usdibl_samples.room import move_box


def test_truth_stage_sees_the_truth(sample_member):
    """The member's truth.usda seen from its own test points: nothing escapes (the window's
    directions are open in both), the first surfaces agree in (nearly) every direction."""
    d, room, truth = sample_member
    names = list(truth["test_points"])
    pts = np.array([truth["test_points"][k]["position"] for k in names])
    geo = point_geometry(room, d / "truth.usda", pts)
    for n, g in zip(names, geo):
        assert g["escaped_share"] < 0.01 and g["depth_mismatch_share"] < 0.05, (n, g)
        assert g["nearest_stage_m"] == pytest.approx(g["nearest_truth_m"], abs=0.02), (n, g)
        assert point_cause(g) == "appearance" and g["inside_fitted_room"] is True


def test_outside_the_model_and_moved_furniture(sample_member, tmp_path):
    """The sample room's oracle against seed 7's truth.usda (a 4.1 m room centred where the
    sample room's 6 m one is): a point 0.5 m beyond seed 7's wall_xneg is outside the model; the
    cabinet moved by 1.5 m in the truth: the point 0.3 m over the model's cabinet sees other
    geometry, the cabinet's own top nearest."""
    d, room, truth = sample_member
    rf.make_member(tmp_path / "m7", 7, res=16, supersample=1, views=0, texels_per_m=8.0)
    g = point_geometry(room, tmp_path / "m7" / "truth.usda", np.array([[-2.6, 1.0, 0.0]]))[0]
    assert g["escaped_share"] >= 0.3 and g["inside_fitted_room"] is False and point_cause(g) == "outside_model", g
    # the same escaping view from inside the fitted room's bounds leaves through a wrong opening
    assert point_cause({**g, "inside_fitted_room": True}) == "geometry"
    cab = room.box("cabinet")
    moved = move_box(room, "cabinet", cab.centre + np.array([-1.5, 0.0, 0.0]))
    over = np.array([[float(cab.centre[0]), float(cab.hi[1]) + 0.3, float(cab.centre[2])]])
    g = point_geometry(moved, d / "truth.usda", over)[0]
    assert g["face_mismatch_share"] >= MISMATCH_SHARE and g["escaped_share"] < OUTSIDE_SHARE, g
    assert g["mismatch_mesh"] is not None and "cabinet" in g["mismatch_mesh"].lower(), g
    assert point_cause(g) == "geometry"
    assert g["nearest_stage_m"] == pytest.approx(0.3, abs=0.02)
