"""Light detection on whole rooms with known truth (issue 12 part 2, issue 15's take room).

Lights only: the capture's radiance samples, the focal reach from the data, the focal volume and
the extraction, as the spatial stage runs them (no geometry). Each light is matched by the
family's rule (:func:`usdibl.evaluation.family.match_lights`: centre within 5 cm, normal within
10 degrees, area within 25 %, luminance within 15 %).
"""
from __future__ import annotations

import json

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
    reach = room_reach(s.origins, s.dirs, s.radiance @ w, s.solid_angle)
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
    assert reach.statistics["cell_m"] > 0.25 and reach.bounds[1][0] > disk["centre"][0]
    assert len(ext) == 1
    d = float(np.linalg.norm(np.asarray(ext[0]["centre"]) - disk["centre"]))
    assert d < 0.10, d
    assert "unresolved" in ext[0]["light"].custom.get("unsure", ())
