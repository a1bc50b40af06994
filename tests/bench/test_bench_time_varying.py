"""usdibl bench spatial's time-varying case: the tracks' errors against a truth with known
numbers, and its report (the run itself, 2-3 minutes here, is docs/benchmarks.md's)."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.bench.spatial import _track_errors, time_varying_markdown
from usdibl.spatial.farfield_tracking import FarFieldTrack
from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_tracking import LightTrack, TrackingResult


def _light(name, x):
    m = np.eye(4)
    m[:3, 3] = (x, 2.9, 0.0)
    return AreaLight(shape="rect", world_from_light=m, width=0.5, height=0.5, radiance=(10.0, 10.0, 10.0), name=name)


def test_track_errors_match_lights_by_centre_and_measure_where_on():
    truth = {"lights": [{"name": "key", "centre": [1.0, 2.95, 0.0]}, {"name": "strip", "centre": [-1.0, 2.95, 0.0]}],
             "light_tracks": {"lights": {"key": {"role": "switch", "scale": [1.0, 0.0, 1.0]},
                                         "strip": {"role": "dimmer", "scale": [1.0, 0.5, 0.25]}}},
             "far_field_track": {"scale": [1.0, 0.5, 0.5]}}
    ones = np.ones((3, 3))
    a = LightTrack("Light_1", np.array([1.0, 0.01, 1.02]), ones, np.full(3, 9), np.ones(3, bool), True, 1.0)
    b = LightTrack("Light_2", np.array([1.0, 0.55, 0.25]), ones, np.full(3, 9), np.ones(3, bool), True, 0.75)
    ff = FarFieldTrack(frames=(1, 2, 3), ratio=ones, mean_radiance=np.array([2.0, 1.0, 1.1]), static_mean=2.0,
                       seen=np.full(3, 9), measured=np.ones(3, bool), varies=True, max_change=0.5, noise=0.0,
                       segments=[[1, 1], [2, 3]])
    res = TrackingResult(tracks=(a, b), frames=(1, 2, 3), tolerance=0.01, occlusion_tested=True, far_field=ff)
    err = _track_errors(res, [_light("Light_2", -1.02), _light("Light_1", 0.98)], truth)
    assert err["lights"]["Light_1"]["truth"] == "key" and err["lights"]["Light_2"]["truth"] == "strip"
    # the key's off frame is not divided by its zero truth; where on, 2 %
    assert err["lights"]["Light_1"]["worst_rel_error_on"] == pytest.approx(0.02)
    assert err["lights"]["Light_2"]["worst_rel_error_on"] == pytest.approx(0.1)
    assert err["far_field"]["worst_rel_error"] == pytest.approx(0.1)  # 1.1 / 2 against 0.5
    tv = {"machine": {"cpu": "cpu", "cores": 2}, "take": {"frames": 3, "res": 64, "seconds": 1.0},
          "spatial_emissive_s": 10.0, "spatial_both_s": 15.0, "reflectance_s": 4.0,
          "reflectance_ratio_to_emissive_run": 0.4,
          "tracking": {"ms_per_frame": {"read": 1.0, "lights": 5.0, "far_field": 2.0}, "track_lights_s": 0.1,
                       "ratio_to_read": {"lights": 5.0, "far_field": 2.0, "track_lights": 33.3}}, "errors": err}
    text = "\n".join(time_varying_markdown(tv))
    assert "| 0.40 of the emissive run |" in text and "| 5.0x reading |" in text and "1.50" in text
    assert "Light_1 = key (switch)" in text and "worst per-frame error of its mean radiance (relative to frame 1) 10.0 %" in text
