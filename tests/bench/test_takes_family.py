"""The take family's summary and table (usdibl.bench.takes_family) on hand-made take records."""
from __future__ import annotations

import math

from usdibl.bench.takes_family import takes_markdown, takes_summary

from usdibl_samples.lit_room_video import take_variant


def _take(seed: int, worst: float, ratio: float, rgb: float, track: float, walls: float) -> dict:
    return {"seed": seed, "variant": take_variant(seed).record(), "track_worst": track,
            "summary": {"joined_worst_error": worst, "worst_ratio_changing": ratio, "worst_ratio_changing_rgb": rgb,
                        "worst_joined_at": [1003, "near_key"], "worst_ratio_at": [1004, "near_lamp"],
                        "target_error_met": worst < 0.1, "target_ratio_met": ratio <= 1 / 3,
                        "target_ratio_met_rgb": rgb <= 1 / 3},
            "walls": {"median_abs_error": walls, "registered": {"median_abs_error": walls / 2}},
            "seconds": {"total": 100.0}}


def test_a_refused_take_fails_every_target_and_the_rest_give_the_distribution():
    recs = [_take(0, 0.057, 0.47, 0.14, 0.008, 0.124), _take(1, 0.19, 0.2, 0.1, 0.02, 0.04),
            {"seed": 2, "variant": take_variant(2).record(), "failed": "tracking refused: x: no light seen",
             "lights_extracted": 4, "room_fit": {"min": [0, 0, 0], "max": [1, 2.07, 1]}, "seconds": {"total": 50.0}}]
    s = takes_summary(recs)
    assert s["takes"] == 3 and s["failed"] == [2]
    assert (s["target_error_met"], s["target_ratio_met"], s["target_ratio_met_rgb"]) == (1, 1, 2)
    assert s["tracks_met"] == 2 and s["walls_met"] == 1
    assert s["joined_worst_error"]["worst"] == 0.19 and math.isclose(s["worst_ratio_changing"]["median"], 0.335)
    md = takes_markdown({"machine": {"cpu": "test", "cores": 2}, "seeds": [0, 1, 2], "sizes": {}, "takes": recs,
                         "summary": s})
    assert "| 2 |" in md and "failed: no light seen" in md and "true 2.86" in md
    assert "| irradiance < 10 % at every point and frame | 1 |" in md
