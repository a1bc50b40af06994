"""The time-varying truth of issue 15 part 2: lit_room_video's captures and per-frame light states."""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.capture.frames import read_image
from usdibl.capture.manifest import load_capture
from usdibl.probe.latlong import world_to_latlong

from usdibl_samples.lit_room_video import (COLOUR_TARGET, DIMMER_END, REC709_LUMA, light_states, lit_room_video,
                                           video_room)

FRAMES = 12


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("lit_room_video")
    spatial, temporal = lit_room_video(out, frames=FRAMES, res=64, spatial_res=32, grid=(1, 1, 2), supersample=1,
                                       texels_per_m=16.0)
    return spatial, temporal, json.loads((temporal.parent / "truth.json").read_text())


def test_states_switch_dim_change_colour_and_hold():
    room = video_room()
    st = light_states(room, 24)
    key, strip, lamp, accent = (st[n] for n in ("key", "strip", "lamp", "accent"))
    assert key["scale"][0] == 1 and key["scale"][12] == 0 and key["scale"][-1] == 1
    assert set(np.unique(key["scale"])) == {0.0, 1.0}
    assert strip["scale"][0] == 1 and strip["scale"][-1] == pytest.approx(DIMMER_END)
    assert np.all(np.diff(strip["scale"]) <= 0) and len(np.unique(strip["scale"])) > 6  # a ramp, not a step
    base = np.asarray(room.light("lamp").radiance, np.float64)
    assert np.all(lamp["scale"] == 1)
    # the colour moves but the lamp's luminance stays
    lum = (base * lamp["colour"]) @ REC709_LUMA
    assert np.allclose(lum, base @ REC709_LUMA, rtol=1e-12)
    end = lamp["colour"][-1] / lamp["colour"][-1][1]
    assert np.allclose(end, np.asarray(COLOUR_TARGET) / COLOUR_TARGET[1])
    assert np.all(accent["scale"] == 1) and np.all(accent["colour"] == 1)


def test_captures_share_the_world_and_record_the_truth(made):
    spatial, temporal, truth = made
    s, t = load_capture(spatial), load_capture(temporal)
    assert s.probe.projection == t.probe.projection == "latlong"
    assert len(s.probe.frames) == 2 and len(t.probe.frames) == FRAMES
    assert (s.up_axis, s.meters_per_unit) == (t.up_axis, t.meters_per_unit) == ("Y", 1.0)
    tracks = truth["light_tracks"]
    assert tracks["frames"] == list(t.probe.frames)
    assert set(tracks["lights"]) == {"key", "strip", "lamp", "accent"}
    for name, rec in tracks["lights"].items():
        assert len(rec["scale"]) == FRAMES and np.shape(rec["colour"]) == (FRAMES, 3), name


def test_a_light_pixel_reads_base_times_scale_times_colour(made):
    _, temporal, truth = made
    t = load_capture(temporal)
    poses = t.probe.world_from_probe()
    lights = {l["name"]: l for l in truth["lights"]}
    for name, rec in truth["light_tracks"]["lights"].items():
        centre = np.asarray(lights[name]["centre"])
        for k in (0, FRAMES // 2, FRAMES - 1):
            img = read_image(t.probe.images[k])
            d = poses[k][:3, :3].T @ (centre - poses[k][:3, 3])
            u, v = world_to_latlong(d)
            h, w = img.shape[:2]
            pix = img[int(v * h), int(u * w)].astype(np.float64)
            want = np.asarray(rec["base_radiance"]) * rec["scale"][k] * np.asarray(rec["colour"][k])
            assert np.allclose(pix, want, rtol=1e-5, atol=1e-3), (name, k, pix, want)
