"""Light detection on whole rooms with known truth (issue 12 part 2, issue 15's take room).

Lights only: the capture's radiance samples, the focal reach from the data, the focal volume and
the extraction, as the spatial stage runs them (no geometry). Each light is matched by the
family's rule (:func:`usdibl.evaluation.family.match_lights`: centre within 5 cm, normal within
10 degrees, area within 25 %, luminance within 15 %).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from usdibl.capture.colour import WORKING_SPACE, luminance_weights
from usdibl.capture.manifest import load_capture
from usdibl.evaluation.family import match_lights
from usdibl.spatial.focal.reach import room_reach
from usdibl.spatial.focal_stage import FocalSettings, compute_focal
from usdibl.spatial.radiance_samples import radiance_samples


def _extract(manifest):
    cap = load_capture(manifest)
    s = radiance_samples(cap)
    w = luminance_weights(WORKING_SPACE)
    reach = room_reach(s.origins, s.dirs, s.radiance @ w, s.solid_angle, frames=s.frame)
    foc = compute_focal(cap, FocalSettings(bounds=reach.bounds, threads=1), samples=s)
    out = []
    for i, x in enumerate(foc.extraction.lights):
        rad = np.asarray(x.radiance, np.float64)
        y = float(rad @ w)
        out.append({"name": f"Light_{i + 1}", "shape": x.shape, "centre": x.centre.tolist(),
                    "normal": x.emission_direction.tolist(), "area": float(x.area), "radiance": rad.tolist(),
                    "luminance": y, "power": float(np.pi * y * x.area), "light": x})
    return out, reach


def test_take_room_all_four_ceiling_lights_found(tmp_path):
    """The take of usdibl_samples.lit_room_video (static capture: 2 x 2 x 2 lat-longs of 128 px):
    key (1500 nits), lamp, strip (1.2 x 0.3 m, 480 - 540 nits) and accent (600 nits, 2.4 m from
    the grid). Before the own-ray refit the strip and the accent were not extracted: their
    search windows (1.6 - 2.5 m) held each other's bright rays."""
    from usdibl_samples.lit_room_video import lit_room_video, video_room

    spatial, _ = lit_room_video(tmp_path, frames=1, res=16, spatial_res=128)
    w = luminance_weights(WORKING_SPACE)
    true = [{"name": x.name, "shape": "rect", "centre": np.asarray(x.centre, float).tolist(), "normal": [0.0, -1.0, 0.0],
             "area": x.width * x.height, "luminance": float(np.asarray(x.radiance) @ w), "energy_share": 0.25}
            for x in video_room().lights]
    ext, _ = _extract(spatial)
    m = match_lights(true, ext)
    found = {p["name"]: p["found"] for p in m["per_light"]}
    assert found == {"key": True, "strip": True, "lamp": True, "accent": True}, m["per_light"]
    assert m["extracted"] == 4 and m["unmatched_power_share"] == 0.0
    strip = [e for e in ext if e["light"].width > 2 * e["light"].height or e["light"].height > 2 * e["light"].width]
    assert len(strip) == 1 and abs(strip[0]["area"] - 0.36) < 0.25 * 0.36
    assert "own-rays" in strip[0]["light"].flags
    # against the room's box the four panels go onto the ceiling: the rays left them tilted by up
    # to 11 degrees and 1 - 2 cm off it (issue 15: 28 % of the irradiance 0.8 m below the key)
    from usdibl.spatial.light_extraction.room import lights_inside_room

    room = video_room()
    kept, _ = lights_inside_room([e["light"] for e in ext], np.eye(3), np.asarray(room.bounds_min),
                                 np.asarray(room.bounds_max))
    tilts = [math.degrees(math.acos(min(1.0, -float(x.emission_direction[1])))) for x in kept]
    assert max(tilts) < 1e-6 and all("on_face" in x.flags for x in kept), tilts
    for x in kept:
        t = min(true, key=lambda q: float(np.linalg.norm(np.asarray(q["centre"]) - x.centre)))
        assert abs(x.centre[1] - t["centre"][1]) < 0.005
        power = float(np.asarray(x.radiance) @ w) * x.area / (t["luminance"] * t["area"])
        assert abs(power - 1) < 0.08, (t["name"], power)


def test_far_lamp_reached_found_and_flagged_unresolved(tmp_path):
    """Family seed 5 (9 x 9 m room, night windows, sensor noise): its one disk (0.39 m^2, 100 %
    of the light energy) hangs flush 6.3 m from the probes, two pixels of a 128-wide lat-long.
    Before: the reach stopped 3 m out (its 53 meeting points filled no 25 cm cell five deep) and
    its voxels (cv 0.27 - 0.31) failed the photo-consistency of 0.25: nothing was extracted.
    Now the lamp is extracted where it is, and since two pixels cannot fix its size and facing it
    is flagged ``unresolved`` rather than passed off as a measured light."""
    from usdibl_samples.room_family import make_member

    member = make_member(tmp_path / "room", 5, res=128, views=0)
    truth = json.loads((tmp_path / "room" / "truth.json").read_text())
    (disk,) = truth["all_lights"]
    ext, reach = _extract(member)
    assert reach.statistics["rounds"][0]["cell_m"] > 0.25 and reach.bounds[1][0] > disk["centre"][0]
    assert len(ext) == 1
    d = float(np.linalg.norm(np.asarray(ext[0]["centre"]) - disk["centre"]))
    assert d < 0.10, d
    assert "unresolved" in ext[0]["light"].custom.get("unsure", ())


def _in_true_room(ext, spec):
    """The extracted lights against the room's true box (as the spatial stage applies its fitted one)."""
    from usdibl.spatial.light_extraction.room import lights_inside_room

    sx, sy, sz = spec["size"]
    kept, _ = lights_inside_room([e["light"] for e in ext], np.eye(3), [-sx / 2, 0, -sz / 2], [sx / 2, sy, sz / 2])
    w = luminance_weights(WORKING_SPACE)
    return [{"name": f"Light_{i + 1}", "shape": x.shape, "centre": x.centre.tolist(),
             "normal": x.emission_direction.tolist(), "area": float(x.area), "luminance": float(np.asarray(x.radiance) @ w),
             "power": float(np.pi * float(np.asarray(x.radiance) @ w) * x.area), "light": x} for i, x in enumerate(kept)]


def test_flush_panel_beside_a_hanging_ball_both_found(tmp_path):
    """Family seed 8 (128 px lat-longs): a flush 1.03 x 0.36 m panel (74 % of the light energy)
    and a 23 cm ball hanging 1.3 m from it, 0.5 m from the probes. Before the fourth session
    neither was found: the panel's rect collapsed to zero extent on the right plane (5 % stray
    bright rays widened the trimmed box; best disk residual 0.60, skipped) and the ball's window
    held the panel's rays (its triangulated centre 21 cm off, fitted as a 6 cm^2 rect). Now the
    panel is found to 1 cm with its area, and the ball to 1-3 cm."""
    from usdibl_samples.room_family import make_member, room_spec

    member = make_member(tmp_path / "room", 8, res=128, views=0)
    truth = json.loads((tmp_path / "room" / "truth.json").read_text())
    ext, _ = _extract(member)
    ext = _in_true_room(ext, room_spec(8))
    m = match_lights(truth["all_lights"], ext)
    found = {p["name"]: p["found"] for p in m["per_light"]}
    assert found == {"light_0": True, "light_1": True}, m["per_light"]
    assert m["extracted"] == 2 and m["unmatched_power_share"] == 0.0
    panel = next(e["light"] for e in ext if e["shape"] == "rect")
    assert panel.fit_residual < 0.1                          # measured 0.036
    assert abs(panel.area / (1.028 * 0.364) - 1) < 0.05     # measured 0.1 %


def test_wall_disk_seen_head_on_is_a_disk(tmp_path):
    """Family seed 17 (128 px, sensor and tracking noise): a 1.26 m^2 disk on a wall 3.6 m from the
    probes, 66 % of the light energy, seen head-on. Disk and ball cast the same bright rays from
    there and the ball won (radius 0.6 m, its centre on the wall, so 60 cm into the room once
    kept inside it: 100 % of the power unmatched). A ball centred on a wall would cut it: against
    the room's box it is the disk on the wall, found by the matching rule."""
    from usdibl_samples.room_family import make_member, room_spec

    member = make_member(tmp_path / "room", 17, res=128, views=0)
    truth = json.loads((tmp_path / "room" / "truth.json").read_text())
    ext, _ = _extract(member)
    ext = _in_true_room(ext, room_spec(17))
    m = match_lights(truth["all_lights"], ext)
    found = {p["name"]: p["found"] for p in m["per_light"]}
    assert found["light_3"], m["per_light"]
    disk = next(e for e in ext if "ball_on_face" in e["light"].flags)
    assert disk["shape"] == "disk" and np.allclose(disk["normal"], [-1.0, 0.0, 0.0])
    assert m["unmatched_power_share"] < 0.5                  # the wall ball 3.5 m away stays unresolved
