"""Timing that never drifts: held rotation/SH, shot alignment, causal filter, fps and --frames."""
import json

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from usdibl.capture.frames import write_exr
from usdibl.errors import OutputError
from usdibl.temporal.filter import causal_kind, filter_lag, window_weights
from usdibl.temporal.outputs import time_code, time_decisions
from usdibl.usd.lux import HOLD_FRACTION, held_times
from usdibl.usd.stage import Provenance
from usdibl.usd.temporal_layer import DOME_PATH, TemporalLayer, existing_frames, write_temporal_layer


def _yaw(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _layer(tmp_path, frames=(1001, 1002, 1003)):
    for f in frames:
        write_exr(tmp_path / f"p.{f}.exr", np.full((2, 4, 3), f, np.float32))
    sh = [np.full((9, 3), float(i)) for i in range(len(frames))]
    layer = TemporalLayer(frames=list(frames), fps=24.0, textures=[f"./p.{f}.exr" for f in frames], sh=sh,
                          sh_order=2, rotations=[_yaw(10.0 * i) for i in range(len(frames))])
    path = write_temporal_layer(tmp_path / "t.usda", layer, Provenance(command="test", parameters={"frames": "all"}))
    return Usd.Stage.Open(str(path))


def test_orient_and_sh_hold_with_the_texture_between_frames(tmp_path):
    stage = _layer(tmp_path)
    dome = stage.GetPrimAtPath(DOME_PATH)
    orient = UsdGeom.Xformable(dome).GetOrderedXformOps()[0].GetAttr()
    sh = dome.GetAttribute("usdibl:sh:coefficients")
    tex = dome.GetAttribute("inputs:texture:file")
    def q(t):
        v = orient.Get(t)
        return np.array([v.GetReal(), *v.GetImaginary()])

    for i, f in enumerate((1001, 1002)):
        for dt in (0.0, 0.25, 0.5, 0.999):
            t = f + dt
            # USD interpolates between the frame's sample and its equal closing sample: the
            # result is the frame's value up to float32 rounding of that lerp (one ulp)
            np.testing.assert_allclose(q(t), q(f), rtol=0, atol=2 * np.finfo(np.float32).eps)
            assert np.array_equal(np.array(sh.Get(t)), np.full((9, 3), float(i), np.float32))
            assert tex.Get(t).path.endswith(f"p.{f}.exr")
        assert np.abs(q(f + 1) - q(f)).max() > 1e-2
    m = np.array(UsdGeom.Xformable(dome).ComputeLocalToWorldTransform(1001.5))[:3, :3]
    np.testing.assert_allclose(m.T, _yaw(0.0), atol=1e-6)
    m = np.array(UsdGeom.Xformable(dome).ComputeLocalToWorldTransform(1002.5))[:3, :3]
    np.testing.assert_allclose(m.T, _yaw(10.0), atol=1e-6)   # the frame's orient, not 15 degrees


def test_held_times_close_just_before_the_next_frame():
    got = held_times([1.0, 2.0, 4.0])
    assert got == [(1.0, 0), (2.0 - HOLD_FRACTION, 0), (2.0, 1), (4.0 - 2 * HOLD_FRACTION, 1), (4.0, 2)]
    assert held_times([5.0]) == [(5.0, 0)]


def test_start_frame_aligns_the_first_capture_frame_to_the_shot():
    # capture at 25 fps from frame 1, shot at 24 fps from 1001
    assert time_code(1, 25.0, 24.0, (1, 1001)) == 1001.0
    assert time_code(26, 25.0, 24.0, (1, 1001)) == pytest.approx(1025.0)   # one second later
    assert time_code(7, 25.0, None, (1, 1001)) == 1007.0
    assert time_code(26, 25.0, 24.0) == pytest.approx(24.96)                # unaligned: from zero

    class Cap:
        fps = 25.0
    d = time_decisions(Cap(), 24.0, (1.0, 1001.0))["time_codes"]
    assert d["start"] == {"capture_frame": 1.0, "shot_frame": 1001.0} and "1001" in d["rule"]
    assert time_decisions(Cap(), None) == {}


def test_causal_filter_uses_only_past_frames_with_its_lag():
    w = window_weights("gaussian-causal", 5, 6, 10)
    assert set(w) == {4, 5, 6} and sum(w.values()) == pytest.approx(1.0, abs=1e-15)
    g = np.exp(-0.5 * np.array([4.0, 1.0, 0.0]))
    np.testing.assert_allclose([w[4], w[5], w[6]], g / g.sum())
    assert window_weights("box-causal", 5, 0, 10) == {0: 1.0}
    assert filter_lag("gaussian-causal", 5) == pytest.approx((2 * g[0] + g[1]) / g.sum())
    assert filter_lag("box-causal", 3) == pytest.approx(0.5) and filter_lag("gaussian", 5) == 0.0
    assert causal_kind("triangle") == "triangle-causal" and causal_kind("none") == "none"


def test_fps_default_is_said_in_the_summary(tmp_path):
    from usdibl.temporal.outputs import fps_note

    class Cap:
        fps = 25.0
        path = tmp_path / "capture.json"
    Cap.path.write_text(json.dumps({"usdibl_capture": 1}))
    assert "25 fps ASSUMED" in fps_note(Cap())
    Cap.path.write_text(json.dumps({"usdibl_capture": 1, "fps": 25}))
    assert fps_note(Cap()) == ""


def test_frames_into_another_ranges_output_is_refused(tmp_path):
    from usdibl.cli.temporal import _check_frames_update

    _layer(tmp_path)
    assert existing_frames(tmp_path / "t.usda") == "all"
    (tmp_path / "t.usda").rename(tmp_path / "temporal.usda")
    with pytest.raises(OutputError, match="holds a temporal output of frames all"):
        _check_frames_update(str(tmp_path), "1001:1002")
    _check_frames_update(str(tmp_path), None)            # the whole range: nothing is lost
    _check_frames_update(str(tmp_path / "new"), "1001:1002")
