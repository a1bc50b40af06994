"""`usdibl analyze`: decides correctly on captures built to need each answer."""
import json

import numpy as np
import pytest
from pxr import Usd

from usdibl.analyze import analyze_capture, choose_sh_and_lights, held_segments, cube_normals
from usdibl.capture.manifest import load_capture
from usdibl.probe.latlong import latlong_directions
from usdibl.probe.resample import resample_latlong
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl_samples.environment import write_environment_capture

TOL = 0.05


@pytest.fixture(scope="module")
def pano(hdri):
    return np.array(hdri("courtyard"))


def _cap(tmp_path, pano, gains, name, noise=0.0, translate=None):
    cap = write_environment_capture(pano, tmp_path / name, frames=range(1, len(gains) + 1), size=96, gains=gains,
                                    supersample=2)
    if noise or translate is not None:
        from usdibl.capture.frames import read_image, write_exr
        rng = np.random.default_rng(7)
        for f in range(1, len(gains) + 1):
            p = tmp_path / name / "probe" / f"probe.{f:04d}.exr"
            img = read_image(p)
            write_exr(p, img * (1 + noise * rng.standard_normal(img.shape)).astype(np.float32))
        if translate is not None:
            data = json.loads(cap.manifest.read_text())
            for i, pose in enumerate(data["probe"]["poses"]):
                pose["world_from_probe"][0][3] = translate * i
            cap.manifest.write_text(json.dumps(data))
    return load_capture(cap.manifest)


def test_static_scene_with_sensor_noise_is_a_static_dome(tmp_path, pano):
    a = analyze_capture(_cap(tmp_path, pano, [1.0] * 6, "static", noise=0.05), TOL)
    assert a.dome == "static" and a.held_segments == [[1, 6]]
    assert a.errors["dome"] < 0.01   # 5% per-pixel noise averages out in irradiance


def test_flickering_scene_is_time_sampled(tmp_path, pano):
    gains = [1.0, 1.3, 0.8, 1.25, 0.9, 1.2]
    a = analyze_capture(_cap(tmp_path, pano, gains, "flicker"), TOL)
    assert a.dome == "time-sampled" and len(a.held_segments) == 6


def test_light_switched_on_gives_two_held_segments(tmp_path, pano):
    a = analyze_capture(_cap(tmp_path, pano, [1.0] * 4 + [1.6] * 4, "step"), TOL)
    assert a.held_segments == [[1, 4], [5, 8]] and a.errors["dome"] < 1e-6


def test_distant_environment_needs_no_spatial_model(tmp_path, pano):
    # the probe moves 0.5 m per frame, but everything is at infinity: one dome does
    a = analyze_capture(_cap(tmp_path, pano, [1.0] * 4, "moving", translate=0.5), TOL)
    assert a.details["position_spread_m"] == pytest.approx(1.5)
    assert a.spatial_model_needed is False and a.errors["spatial"] < 1e-6


def test_room_needs_the_spatial_model(tmp_path):
    from usdibl_samples import captures

    path = captures.spatial(tmp_path / "room", grid=(3, 1, 1), extent_m=1.5, res=64, supersample=1)
    cap = load_capture(path if path.name == "capture.json" else path / "capture.json")
    a = analyze_capture(cap, TOL, width=64)
    # lights 1.5 m apart in a 6 m room: irradiance varies well beyond 5% across 1.5 m
    assert a.spatial_model_needed is True and a.errors["spatial"] > 2 * TOL


def test_sh_order_and_compact_sources():
    # a sky of 1 with a 3 degree sun of 3e3 (about 2.6x the sky's irradiance at zenith)
    d = latlong_directions(256, 128, np.float64)
    sun = np.array([0.4, 0.8, 0.45]) / np.linalg.norm([0.4, 0.8, 0.45])
    lum = np.where(d @ sun > np.cos(np.radians(1.5)), 3e3, np.where(d[..., 1] > 0, 1.0, 0.3))
    c = choose_sh_and_lights(lum, cube_normals(), 0.02)
    table = c["error_table"]
    assert table[0][2] > 0.05          # order 2 without extracting the sun: > 5% (ringing)
    assert c["lights"] == 1 and c["sh_order"] <= 2 and c["sh_error"] <= 0.02
    # a smooth sky needs no light and a low order
    c = choose_sh_and_lights(np.where(d[..., 1] > 0, 1.0 + d[..., 1], 0.3), cube_normals(), 0.02)
    assert c["lights"] == 0 and c["sh_order"] <= 2


def test_real_probe_order_2_near_the_ramamoorthi_hanrahan_anchor(hdri):
    # sunset (sun near the horizon): order 2 gives ~1% mean irradiance error (measured 1.1%)
    lum = resample_latlong(np.array(hdri("sunset")), 256).image @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    c = choose_sh_and_lights(lum, cube_normals(), 0.02)
    assert c["error_table"][0][2] < 0.02 and c["sh_order"] == 2


def test_held_segments_error_is_the_hold_error():
    e = np.array([[1.0, 2.0], [1.01, 2.02], [1.5, 3.0], [1.5, 3.0]])
    segs, err = held_segments(e, [10, 11, 12, 13], 0.05)
    assert segs == [[10, 11], [12, 13]] and err == pytest.approx(0.01, rel=0.02)  # mean of 0.01 and 0.01


def test_temporal_with_tolerance_writes_a_static_dome_and_its_decision(tmp_path, pano):
    cap = _cap(tmp_path, pano, [1.0] * 5, "st", noise=0.02)
    res = run_temporal(cap, tmp_path / "out", TemporalSettings(width=64), tolerance=TOL, sh_order_given=False)
    stage = Usd.Stage.Open(str(res.layer))
    dome = stage.GetPrimAtPath("/World/Lighting/ProbeDome")
    tex = dome.GetAttribute("inputs:texture:file")
    assert tex.GetTimeSamples() == [] and tex.Get().path == "./textures/probe.0001.exr"
    assert len(list((tmp_path / "out/textures").iterdir())) == 1
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 5)
    analysis = stage.GetRootLayer().customLayerData["usdibl"]["decisions"]["analysis"]
    assert analysis["dome"] == "static" and dome.GetAttribute("usdibl:sh:order").Get() == analysis["sh_order"]


def test_spatial_with_tolerance_writes_one_dome_when_the_scene_needs_no_model(tmp_path, pano):
    """Model only what the scene requires: a distant environment seen from moving positions."""
    from pxr import Usd, UsdLux

    from usdibl.analyze import irradiance_brute_force, world_panorama
    from usdibl.capture.colour import luminance_weights
    from usdibl.capture.frames import read_image
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    cap = _cap(tmp_path, pano, [1.0] * 3, "moving3", translate=0.5)
    res = run_spatial(cap, tmp_path / "out", SpatialSettings(analysis_tolerance=TOL))
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == [".usdibl-output.json", "report.json", "spatial.usda", "textures"]
    stage = Usd.Stage.Open(str(res.layer))
    lights = [p for p in stage.Traverse() if p.HasAPI(UsdLux.LightAPI)]
    assert len(lights) == 1 and lights[0].IsA(UsdLux.DomeLight_1)
    tex = read_image(UsdLux.DomeLight_1(lights[0]).GetTextureFileAttr().Get().resolvedPath)
    # the centre probe (frame 2), world-aligned: its irradiance is every position's within 1%
    np.testing.assert_array_equal(tex, world_panorama(cap, 1, tex.shape[1]))
    normals = np.eye(3)
    w = luminance_weights()
    e_dome = irradiance_brute_force(tex @ w, normals)
    for i in range(3):
        e = irradiance_brute_force(world_panorama(cap, i, tex.shape[1]) @ w, normals)
        np.testing.assert_allclose(e_dome, e, rtol=0.01)
    decisions = json.loads((out / "report.json").read_text())["decisions"]
    assert decisions["analysis"]["spatial_model_needed"] is False and decisions["model"].startswith("one dome")
    assert "one dome" in res.summary and res.lights == ()


def test_light_on_for_half_the_shot_enters_at_full_power():
    # a sky and, in frames 5-8 only, a 3 degree sun of 3e3: the decision must hold on the sunny
    # frames (the mean of all frames, the sun at half power, would need no light at 5%)
    from usdibl.analyze import analyze_panoramas

    tol = 0.05
    d = latlong_directions(128, 64, np.float64)
    sun = np.array([0.4, 0.8, 0.45]) / np.linalg.norm([0.4, 0.8, 0.45])
    sky = np.where(d[..., 1] > 0, 1.0, 0.3)
    sunny = np.where(d @ sun > np.cos(np.radians(1.5)), 3e3, sky)
    lums = [sky] * 4 + [sunny] * 4
    frames = list(range(1, 9))
    half = analyze_panoramas(lums, frames, np.zeros((8, 3)), tol)
    on = analyze_panoramas(lums[4:], frames[4:], np.zeros((4, 3)), tol)
    assert (half.lights, half.sh_order) == (on.lights, on.sh_order) == (1, 1)
    assert on.errors["sh"] <= half.errors["sh"] <= tol   # the worst frame's error, within the tolerance
    mean = choose_sh_and_lights(np.mean(np.stack(lums), axis=0), cube_normals(), tol)
    assert (mean["lights"], mean["sh_order"]) == (0, 2)
    sunny_err = choose_sh_and_lights(sunny, cube_normals(), tol)["error_table"][0][2]
    assert sunny_err > tol   # what the mean's decision would have cost on a sunny frame


def test_light_variation_reports_which_lights_vary_with_ranges_and_hidden_frames():
    """usdibl.analyze.light_variation on tracks with known numbers (the report of ``usdibl analyze
    TAKE --spatial OUT``): a switched light varies with its range, a steady one does not, hidden
    frames are named by frame number, and a frame no light is seen in is listed."""
    from usdibl.analyze import light_variation
    from usdibl.spatial.light_tracking import NOISE_SIGMAS, LightTrack, TrackingResult

    f = 4
    key = LightTrack(name="key", scale=np.array([1.0, 0.0, 0.0, 1.0]), colour=np.ones((f, 3)),
                     pixels=np.array([9, 9, 0, 9]), measured=np.array([True, True, False, True]), varies=True,
                     max_change=1.0, flags=("hidden-frames",), noise=0.002)
    lamp = LightTrack(name="lamp", scale=np.array([1.0, 1.004, 0.998, 1.0]),
                      colour=np.array([[1.0, 1.0, 1.0], [0.9, 1.0, 1.2], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]),
                      pixels=np.array([5, 5, 0, 5]), measured=np.array([True, True, False, True]), varies=False,
                      max_change=0.004, flags=("hidden-frames",), noise=0.001)
    res = TrackingResult(tracks=(key, lamp), frames=(1001, 1002, 1003, 1004), tolerance=0.01, occlusion_tested=True)
    rep = light_variation(res)
    assert rep["varying"] == ["key"] and rep["frames_without_light"] == [1003] and rep["far_field"] is None
    k, l = rep["lights"]["key"], rep["lights"]["lamp"]
    assert k["varies"] and k["intensity_range"] == [0.0, 1.0] and k["hidden_frames"] == [1003]
    assert not l["varies"] and l["intensity_range"] == [0.998, 1.004]
    assert l["colour_range"] == [[0.9, 1.0, 1.0], [1.0, 1.0, 1.2]]
    assert l["bound"][0] == pytest.approx(0.01 + NOISE_SIGMAS * 0.001)
    json.dumps(rep, allow_nan=False)  # plain data
