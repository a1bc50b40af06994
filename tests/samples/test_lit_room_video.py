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


# --------------------------------------------------------------------------------------------
# the interreflecting truth (issue 15 part 3): a reflectance scene path traced per basis

IR_FRAMES = 8


@pytest.fixture(scope="module")
def interreflecting(tmp_path_factory):
    out = tmp_path_factory.mktemp("lit_room_video_ir")
    spatial, temporal = lit_room_video(out, frames=IR_FRAMES, res=32, spatial_res=32, grid=(1, 1, 2), supersample=1,
                                       texels_per_m=16.0, truth="interreflecting", spp=8)
    return spatial, temporal, json.loads((temporal.parent / "truth.json").read_text())


def _frame(temporal, k):
    return read_image(load_capture(temporal).probe.images[k]).astype(np.float64)


def test_interreflecting_truth_records_basis_and_far_field_track(interreflecting):
    from usdibl_samples.lit_room_video import CLOUD_END, FAR_FIELD, far_field_track, frame_weights

    spatial, temporal, truth = interreflecting
    assert truth["truth"] == "interreflecting"
    assert set(truth["basis"]) == {"key", "strip", "lamp", "accent", FAR_FIELD}
    assert all((temporal.parent / p).is_file() for p in truth["basis"].values())
    ff = truth["far_field_track"]["scale"]
    assert ff[0] == 1.0 and ff[-1] == pytest.approx(CLOUD_END) and np.all(np.diff(ff) <= 0)
    assert np.allclose(ff, far_field_track(IR_FRAMES))
    w = frame_weights(truth)
    assert w["key"].shape == (IR_FRAMES, 3) and np.allclose(w[FAR_FIELD][:, 0], ff)


def test_window_pixels_follow_the_far_field_track_exactly(interreflecting):
    # through the window the probe sees only the far field's basis (the lights' bases have the
    # dome switched off), so those pixels scale by the track: the same basis image every frame
    from usdibl_samples.lit_room_video import CLOUD_END

    _, temporal, truth = interreflecting
    first, last = _frame(temporal, 0), _frame(temporal, IR_FRAMES - 1)
    t = load_capture(temporal)
    pose = t.probe.world_from_probe()[0]
    centre = np.asarray(truth["windows"][0]["centre"])
    d = pose[:3, :3].T @ (centre - pose[:3, 3])
    u, v = world_to_latlong(d)
    h, w = first.shape[:2]
    i, j = int(v * h), int(u * w)
    assert first[i, j].sum() > 0
    assert np.allclose(last[i, j], CLOUD_END * first[i, j], rtol=1e-4)


def test_walls_respond_to_the_lights(interreflecting):
    # the floor below the key light darkens when the key is off (the emissive truth's could not)
    from usdibl_samples.lit_room_video import light_states

    _, temporal, truth = interreflecting
    room = video_room(16.0)
    key = np.asarray(room.light("key").centre)
    st = light_states(room, IR_FRAMES)
    off = int(np.flatnonzero(st["key"]["scale"] == 0)[0])
    pose = load_capture(temporal).probe.world_from_probe()[0]
    d = pose[:3, :3].T @ (np.array([key[0], 0.0, key[2]]) - pose[:3, 3])
    u, v = world_to_latlong(d)
    before, during = _frame(temporal, 0), _frame(temporal, off)
    h, w = before.shape[:2]
    i, j = int(v * h), int(u * w)
    patch = (slice(max(i - 1, 0), i + 2), slice(max(j - 1, 0), j + 2))
    yb, yd = (img[patch] @ REC709_LUMA for img in (before, during))
    assert yd.mean() < 0.6 * yb.mean(), (yd.mean(), yb.mean())


def test_a_frame_is_the_whole_scene_rendered_at_its_states(interreflecting):
    # linearity: frame 0 (all at base) composed from the basis = truth.usda path traced directly,
    # at the lights' bases' sub-pixel rays (a pixel partly covering a light blends it the same way)
    from usdibl_samples.lit_room_video import LIGHT_SUPERSAMPLE, _path_traced

    _, temporal, _ = interreflecting
    t = load_capture(temporal)
    direct = _path_traced(temporal.parent / "truth.usda", t.probe.world_from_probe()[0], 32, LIGHT_SUPERSAMPLE, 32, 99,
                          None)
    comp = _frame(temporal, 0)
    y = REC709_LUMA
    lit = (direct @ y) < 100.0  # surfaces, not the lights themselves
    assert (comp @ y)[lit].sum() == pytest.approx((direct @ y)[lit].sum(), rel=0.03)


def test_interreflecting_truth_needs_latlong_and_a_known_truth(tmp_path):
    with pytest.raises(ValueError, match="lat-long"):
        lit_room_video(tmp_path, frames=1, res=32, spatial=False, projection="mirrorball", truth="interreflecting")
    with pytest.raises(ValueError, match="truth must be"):
        lit_room_video(tmp_path, frames=1, res=32, spatial=False, truth="painted")


def test_a_moving_probe_renders_the_basis_per_pose(tmp_path):
    # the temporal capture alone, a moving probe: one render per basis and distinct pose
    _, temporal = lit_room_video(tmp_path, frames=2, res=16, supersample=1, spatial=False, moving=True,
                                 truth="interreflecting", spp=2)
    truth = json.loads((temporal.parent / "truth.json").read_text())
    assert truth["interreflection"]["basis_renders"] == 2 * len(truth["basis"])
    imgs = [_frame(temporal, k) for k in range(2)]
    assert all(img.shape == (8, 16, 3) and np.all(np.isfinite(img)) and img.max() > 100 for img in imgs)
    assert not (temporal.parent.parent / "spatial").exists()
