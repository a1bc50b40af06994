"""The family evaluation's window and far-field measures (issue 12 part 3): an opening on the
true window is found, one 50 cm off is not; the far-field error is relative to the truth and,
for dark far fields, in units of the wall luminance."""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.evaluation.family import OPENING_CENTRE_TOLERANCE_M, far_field_error, opening_matches
from usdibl.spatial.reproject import write_surface_texture
from usdibl_samples import room_family as rf

SEED = 3  #: one window (wall_xpos) onto a uniform overcast sky


@pytest.fixture(scope="module")
def room():
    return rf.build_room(rf.room_spec(SEED), texels_per_m=8.0)


def _stage(tmp_path, corners, unsure=0):
    tmp_path.mkdir(parents=True, exist_ok=True)
    c = np.asarray(corners)
    area = float(np.linalg.norm(c[1] - c[0]) * np.linalg.norm(c[3] - c[0]))
    rep = {"openings": [{"mesh": "wall_xpos", "corners": c.tolist(), "area": area}],
           "decisions": {"unsure_openings": [{"mesh": "floor"}] * unsure}}
    (tmp_path / "report.json").write_text(json.dumps(rep))
    return tmp_path


def test_opening_on_the_window_is_found_one_off_is_not(room, tmp_path):
    r = room.windows[0].rect
    corners = np.array([r.origin, r.origin + r.u, r.origin + r.u + r.v, r.origin + r.v])
    (m,) = opening_matches(room, _stage(tmp_path / "a", corners, unsure=2))
    assert m["found"] and m["distance_m"] < 1e-9 and m["area_ratio"] == pytest.approx(1.0)
    assert m["unsure_regions"] == 2 and m["wall"] == "wall_xpos"
    shift = np.array([0.0, 0.0, OPENING_CENTRE_TOLERANCE_M + 0.25])
    (m,) = opening_matches(room, _stage(tmp_path / "b", corners + shift))
    assert not m["found"] and m["distance_m"] == pytest.approx(0.5)
    (m,) = opening_matches(room, tmp_path / "none")  # no report: nothing cut
    assert not m["found"] and "distance_m" not in m


def test_far_field_error_relative_and_over_the_walls(room, tmp_path):
    img = room.far_field.image.astype(np.float32) * 1.5
    write_surface_texture(tmp_path / "textures" / "farfield.exr", img)
    centre = rf.room_spec(SEED)["probe"]["centre"]
    ff = far_field_error(room, tmp_path, centre, reference_y=2.0)
    assert ff["mean_error"] == pytest.approx(0.5, rel=1e-3) and ff["median_error"] == pytest.approx(0.5, rel=1e-3)
    assert ff["error_over_walls"] == pytest.approx(0.5 * ff["truth_mean_Y"] / 2.0, rel=1e-3)
    assert far_field_error(room, tmp_path, centre)["error_over_walls"] is None
