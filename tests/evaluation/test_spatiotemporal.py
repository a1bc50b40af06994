"""Per-frame irradiance of the joined spatio-temporal model (issue 15 part 3) against the truth.

The take is :func:`usdibl_samples.lit_room_video.lit_room_video` at reduced sizes: a 2x2x2
static capture (128 x 64 lat-long), a 4-frame fixed-probe video (64 x 32); with 4 frames the
key light is off in frame 1003 (index 2), the strip is dimmed to 0.375 there and held at 0.25,
the lamp has its target colour from frame 1003 (luminance kept), the accent is constant.
The spatial stage (default settings), the tracker and the evaluation run as the demo runs them;
irradiance by usdibl_hydra at 256 paths, the truth at a 256-wide lat-long (exact integration).
The numbers asserted were measured on this configuration (docs/reflectance.md has the table).
With 1x1 supersampling (the main fixture) the stage extracts key, lamp and accent (not the strip)
and fits its ceiling at 4.95 m (2 m high), so nothing hides the lights; with the demo's 2x2 the
ceiling is at 2.96 m and hides the key light (the last test, a strict xfail).
"""
from __future__ import annotations

import pytest

from usdibl.errors import CaptureError

#: frame indices evaluated: before the switch, key off (and mid-ramp), after (ramp held)
FRAMES = (0, 2, 3)
BEFORE, OFF, AFTER = FRAMES


def _evaluate(out, supersample: int) -> dict:
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import evaluate_spatiotemporal
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial
    from usdibl.usd.light_tracks import track_lights
    from usdibl_samples.lit_room_video import light_states, lit_room_video, video_room

    static, take = lit_room_video(out / "take", frames=4, res=64, spatial_res=128, supersample=supersample)
    run_spatial(load_capture(static), out / "st", SpatialSettings(), command="test")
    _, entry = track_lights(out / "st", take)
    room = video_room()
    return evaluate_spatiotemporal(room, light_states(room, 4), entry, out / "st" / "spatial.usda", take,
                                   out / "eval", frames=FRAMES, spp=256, width=256)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return _evaluate(tmp_path_factory.mktemp("spatiotemporal_eval"), supersample=1)


def _row(result, index: int, point: str) -> dict:
    return next(r for r in result["rows"] if r["index"] == index and r["point"] == point)


def test_truth_sees_the_switch(result):
    # the key light off: 9.9 against 168 below it (the walls are emissive and do not change)
    assert _row(result, OFF, "near_key")["truth_mean_Y"] < 0.1 * _row(result, BEFORE, "near_key")["truth_mean_Y"]


def test_joined_equals_static_where_every_tracked_light_is_at_its_base(result):
    for r in result["rows"]:
        if r["index"] == BEFORE:
            assert abs(r["joined_error"] - r["spatial_error"]) < 0.005, r["point"]


def test_joined_beats_both_baselines_below_the_switched_light_when_it_is_off(result):
    r = _row(result, OFF, "near_key")
    # measured: joined 40 %, static 1565 %, temporal dome 148 %
    assert r["joined_error"] < r["spatial_error"] / 10
    assert r["joined_error"] < r["temporal_error"] / 2
    c = _row(result, OFF, "centre")  # measured 8.5 % against 122 %
    assert c["joined_error"] < 0.15 and c["joined_error"] < c["spatial_error"] / 5


def test_the_colour_track_shows_in_rgb_not_in_luminance(result):
    r = _row(result, AFTER, "near_lamp")
    # the lamp's colour change keeps its luminance: the luminance errors agree, the RGB one
    # halves (measured 19 % against 40 %)
    assert abs(r["joined_error"] - r["spatial_error"]) < 0.01
    assert r["joined_rgb_error"] < 0.6 * r["spatial_rgb_error"]


@pytest.mark.xfail(strict=True, reason="issue 15 target: irradiance < 10 % at every point in every frame; "
                   "measured worst 49 % (below the strip, which the spatial stage does not extract)")
def test_target_error_everywhere(result):
    assert result["summary"]["target_error_met"]


@pytest.mark.xfail(strict=True, reason="issue 15 target: at most a third of the better of (b), (c) where the "
                   "lights change; measured worst ratio 1.2 (below the strip, untracked)")
def test_target_ratio_where_the_lights_change(result):
    assert result["summary"]["target_ratio_met"]


def test_temporal_dome_needs_latlong_frames(tmp_path):
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import single_probe_frame_stage
    from usdibl_samples.lit_room_video import lit_room_video

    _, take = lit_room_video(tmp_path, frames=1, res=32, supersample=1, spatial=False, projection="mirrorball")
    with pytest.raises(CaptureError, match="lat-long"):
        single_probe_frame_stage(load_capture(take), 0, tmp_path / "eval")


def test_joined_beats_static_below_the_switched_light_in_the_demo_configuration(tmp_path):
    """With the demo's capture (2x2 supersampling) the key light was fitted 5 cm above the
    reconstructed ceiling (3.007 m against 2.956 m) and the ceiling hid it: joined = static,
    the switch changed nothing. Lights behind a fitted surface are now moved just inside
    (usdibl.spatial.light_extraction.room.SNAP_INSET_M)."""
    r = _row(_evaluate(tmp_path, supersample=2), OFF, "near_key")
    assert r["joined_error"] < r["spatial_error"] / 2
