"""The room-box bench's measures (usdibl.bench.geometry_family): face offsets against the true box
and the family distribution, on boxes whose answer is known."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.bench.geometry_family import FACES, face_errors, geometry_summary, true_box


def test_true_box_is_the_family_frame_floor_at_zero_centred_on_x_and_z():
    lo, hi = true_box({"size": [6.0, 3.0, 4.0]})
    np.testing.assert_array_equal(lo, [-3.0, 0.0, -2.0])
    np.testing.assert_array_equal(hi, [3.0, 3.0, 2.0])


def test_face_errors_are_signed_outward():
    tlo, thi = np.array([-3.0, 0.0, -2.0]), np.array([3.0, 3.0, 2.0])
    flo, fhi = np.array([-3.5, 0.1, -2.0]), np.array([2.0, 3.25, 2.0])
    e = face_errors(flo, fhi, tlo, thi)
    assert set(e) == {n for n, _, _ in FACES}
    assert e["xneg"] == pytest.approx(0.5) and e["xpos"] == pytest.approx(-1.0)   # outside +, inside -
    assert e["floor"] == pytest.approx(-0.1) and e["ceiling"] == pytest.approx(0.25)
    assert e["zneg"] == 0.0 and e["zpos"] == 0.0


def test_geometry_summary_counts_wrong_and_flagged_faces():
    right = {n: 0.01 for n, _, _ in FACES}
    wrong = dict(right, xpos=-2.0, ceiling=0.2)
    rooms = [{"face_error": right, "worst": 0.01, "unsure_faces": []},
             {"face_error": wrong, "worst": 2.0, "unsure_faces": ["xpos", "zneg"]},
             {"failed": "GeometryError: ..."}]
    s = geometry_summary(rooms)
    assert s["rooms"] == 2 and s["failed"] == 1
    assert s["wrong_faces"] == 2 and s["wrong_faces_flagged"] == 1 and s["right_faces_flagged"] == 1
    assert s["wrong_faces_over_30cm"] == 1 and s["wrong_faces_over_30cm_flagged"] == 1
    assert s["face_worst_m"] == pytest.approx(2.0) and s["rooms_within_10cm"] == 1
    assert s["face_median_m"] == pytest.approx(0.01)


def test_fitted_face_errors_do_not_count_a_small_yaw_as_a_face_error():
    from usdibl.bench.geometry_family import fitted_face_errors

    tlo, thi = np.array([-4.0, 0.0, -3.0]), np.array([4.0, 3.0, 3.0])
    a = np.radians(2.0)   # the fitted frame yawed 2 degrees; the faces right at their centres
    r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    lo = np.array([-4.0 * np.cos(a), 0.0, -3.0 * np.cos(a)])
    hi = -lo + np.array([0.0, 3.0, 0.0])
    e = fitted_face_errors(r, lo, hi, tlo, thi)
    assert max(abs(v) for v in e.values()) < 1e-12
    # a frame turned by 90 degrees (room x = world -z): faces named in the world
    r90 = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    e = fitted_face_errors(r90, [-3.0, 0.0, -4.5], [3.0, 3.0, 4.0], tlo, thi)
    assert e["xneg"] == pytest.approx(0.5) and e["xpos"] == pytest.approx(0.0) and e["zpos"] == pytest.approx(0.0)
