"""End to end against ground truth: probe frames rendered from a known panorama."""
import json
import os

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

from usdibl.capture.frames import read_image, write_exr
from usdibl.capture.manifest import load_capture
from usdibl.errors import CaptureError, FrameError
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.sh.project import project_latlong
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl.temporal import pipeline as pipeline_mod
from usdibl.temporal.filter import window_weights
from usdibl.usd.validate import validate_stage
from usdibl_samples.environment import render_latlong, write_environment_capture

W = 128
GAINS = [1.0, 1.5, 0.8, 1.2, 1.0]
YAW = 10.0


def _truth(pano, frame_index, world_from_probe, filter_kind="gaussian", width=5, gains=GAINS):
    gain = sum(w * gains[s] for s, w in window_weights(filter_kind, width, frame_index, len(gains)).items())
    return gain * render_latlong(pano, W, world_from_probe=world_from_probe, supersample=4), gain


def _mask_away_from_minus_z(deg):
    d = latlong_directions(W, W // 2, np.float64)
    return np.degrees(np.arccos(np.clip(-d[..., 2], -1, 1))) > deg


def _energy(img, mask):
    return float((img * mask[..., None] * latlong_solid_angles(W, W // 2)[..., None]).sum())


@pytest.fixture(scope="module")
def pano(hdri):
    return np.array(hdri("courtyard"))


@pytest.fixture(scope="module")
def rotating_ortho(tmp_path_factory, pano):
    d = tmp_path_factory.mktemp("ortho")
    cap = write_environment_capture(pano, d / "cap", size=192, yaw_per_frame_deg=YAW, gains=GAINS, supersample=3)
    # a 5-frame window (wider than the default 3): every frame's neighbours +-2 yaw steps away
    res = run_temporal(load_capture(cap.manifest), d / "out", TemporalSettings(width=W, filter_width=5))
    return cap, res, d / "out"


def test_recovers_rotating_flickering_probe(rotating_ortho, pano):
    cap, res, out = rotating_ortho
    # outside the rim cap of every frame in the window (20 deg mask + 2 x 10 deg of yaw + margin)
    mask = _mask_away_from_minus_z(45.0)
    errs, energy = [], []
    for i, frame in enumerate(cap.frames):
        got = read_image(out / "textures" / f"probe.{frame}.exr")
        truth, _ = _truth(pano, i, cap.world_from_probe[i])
        errs.append(float(np.abs(got - truth)[mask].mean() / truth[mask].mean()))
        energy.append(_energy(got, mask) / _energy(truth, mask))
    # measured: 2.3-3.2% mean abs error (192 px ball into 128 lat-long), energy within 0.15%
    assert max(errs) < 0.035, errs
    np.testing.assert_allclose(energy, 1.0, atol=0.005)


def test_filter_follows_the_flicker(rotating_ortho, pano):
    cap, res, out = rotating_ortho
    mask = _mask_away_from_minus_z(45.0)
    base = [_energy(render_latlong(pano, W, world_from_probe=cap.world_from_probe[i], supersample=2), mask)
            for i in range(len(cap.frames))]
    for i, frame in enumerate(cap.frames):
        got = _energy(read_image(out / "textures" / f"probe.{frame}.exr"), mask) / base[i]
        _, gain = _truth(pano, i, cap.world_from_probe[i])
        assert got == pytest.approx(gain, rel=0.005), (i, got, gain)


def test_layer_time_codes_rotation_and_sh(rotating_ortho):
    cap, res, out = rotating_ortho
    stage = Usd.Stage.Open(str(res.layer))
    assert stage.GetTimeCodesPerSecond() == 25 and stage.GetFramesPerSecond() == 25
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1001, 1005)
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetName() == "World"
    dome = UsdLux.DomeLight_1(stage.GetPrimAtPath("/World/Lighting/ProbeDome"))
    assert dome and dome.GetPoleAxisAttr().Get() == "Y" and dome.GetTextureFormatAttr().Get() == "latlong"
    light = UsdLux.LightAPI(dome)
    assert (light.GetIntensityAttr().Get(), light.GetExposureAttr().Get(), light.GetNormalizeAttr().Get()) == (1, 0, False)
    tex = dome.GetTextureFileAttr()
    assert tex.GetTimeSamples() == [1001, 1002, 1003, 1004, 1005]
    assert tex.Get(1003).path == "./textures/probe.1003.exr" and tex.Get().path == "./textures/probe.1001.exr"
    prim = dome.GetPrim()
    assert prim.HasAPI("UsdIblProbeAPI") and prim.GetAttribute("usdibl:sh:order").Get() == 2
    assert prim.GetAttribute("usdibl:filter:kind").Get() == "gaussian"
    assert prim.GetAttribute("usdibl:source:projection").Get() == "mirrorball"
    assert Usd.ColorSpaceAPI(prim).GetColorSpaceNameAttr().Get() == "lin_rec709_scene"
    cache = UsdGeom.XformCache()
    for i, frame in enumerate(cap.frames):
        cache.SetTime(Usd.TimeCode(frame))
        m = cache.GetLocalToWorldTransform(prim)   # row-vector convention
        z = np.array(m.TransformDir(Gf.Vec3d(0, 0, 1)))
        np.testing.assert_allclose(z, cap.world_from_probe[i][:3, :3] @ [0, 0, 1], atol=1e-6)
        # SH: time-sampled, equal to a brute-force projection of the written texture
        coeffs = np.array(prim.GetAttribute("usdibl:sh:coefficients").Get(frame))
        tex_img = read_image(out / "textures" / f"probe.{frame}.exr")
        np.testing.assert_allclose(coeffs, project_latlong(tex_img, 2), rtol=1e-5, atol=1e-6)
    errors = [i for i in validate_stage(stage) if i.severity == "Error"]
    assert not errors, errors
    prov = stage.GetRootLayer().customLayerData["usdibl"]
    assert prov["parameters"]["filter_width"] == 5 and prov["inputs"]["frames"].startswith("5 frames blake2b:")


@pytest.mark.parametrize("projection,dor", [("mirrorball", 4.0), ("latlong", None)])
def test_perspective_ball_and_latlong_probe(tmp_path, pano, projection, dor):
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 4), projection=projection,
                                    size=192 if projection == "mirrorball" else 256, distance_over_radius=dor,
                                    yaw_per_frame_deg=30.0, supersample=3)
    run_temporal(load_capture(cap.manifest), tmp_path / "out", TemporalSettings(width=W, filter_kind="box", filter_width=3))
    mask = _mask_away_from_minus_z(90.0 if dor else 0.0)   # 30 deg yaw per frame moves the cap by 30 deg
    for i in range(3):
        got = read_image(tmp_path / "out" / "textures" / f"probe.{i + 1:04d}.exr")
        truth = render_latlong(pano, W, world_from_probe=cap.world_from_probe[i], supersample=4)
        rel = float(np.abs(got - truth)[mask].mean() / truth[mask].mean())
        assert rel < 0.04, (i, rel)


def test_world_aligned_textures(tmp_path, pano):
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 3), size=192, yaw_per_frame_deg=45.0)
    res = run_temporal(load_capture(cap.manifest), tmp_path / "out",
                       TemporalSettings(width=W, filter_kind="none", texture_frame="world"))
    stage = Usd.Stage.Open(str(res.layer))
    prim = stage.GetPrimAtPath("/World/Lighting/ProbeDome")
    assert not UsdGeom.Xformable(prim).GetOrderedXformOps()
    truth = render_latlong(pano, W, supersample=4)
    # frame 2's ball looked 45 deg away: its rim cap is elsewhere in world space; compare away from both
    d = latlong_directions(W, W // 2, np.float64)
    for i in range(2):
        minus_z = cap.world_from_probe[i][:3, :3] @ [0, 0, -1]
        mask = np.degrees(np.arccos(np.clip(d @ minus_z, -1, 1))) > 30
        got = read_image(tmp_path / "out" / "textures" / f"probe.{i + 1:04d}.exr")
        assert float(np.abs(got - truth)[mask].mean() / truth[mask].mean()) < 0.035


def test_workers_and_chunks_give_identical_results(tmp_path, pano):
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 11), size=96, yaw_per_frame_deg=5.0,
                                    gains=np.linspace(1, 2, 10), supersample=2)
    capture = load_capture(cap.manifest)
    s = TemporalSettings(width=64, filter_width=5)
    one = run_temporal(capture, tmp_path / "one", s, workers=1)
    two = run_temporal(capture, tmp_path / "two", s, workers=2)
    for a, b in zip(one.results, two.results):
        np.testing.assert_array_equal(a.sh, b.sh)
        assert (tmp_path / "one/textures" / a.texture).read_bytes() == (tmp_path / "two/textures" / b.texture).read_bytes()
    # streaming: a single chunk decodes every source frame exactly once
    calls = []
    orig = pipeline_mod._decode

    def counting(capture_, index, *a):
        calls.append(index)
        return orig(capture_, index, *a)

    pipeline_mod._decode = counting
    try:
        pipeline_mod.process_chunk(capture, s, list(range(10)), None)
        assert sorted(calls) == list(range(10))
        calls.clear()
        pipeline_mod.process_chunk(capture, s, [4, 5], None)   # needs the +-2 neighbours of its borders
        assert sorted(calls) == [2, 3, 4, 5, 6, 7]
    finally:
        pipeline_mod._decode = orig
    # a rerun writes the same layer, byte for byte
    first = (tmp_path / "one/temporal.usda").read_bytes()
    run_temporal(capture, tmp_path / "one", s, workers=1)
    assert (tmp_path / "one/temporal.usda").read_bytes() == first


def test_frame_selection(tmp_path, pano):
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1001, 1005), size=64, supersample=1)
    res = run_temporal(load_capture(cap.manifest), tmp_path / "out", TemporalSettings(width=32), frames="1002:1003")
    assert res.frames == (1002, 1003)
    with pytest.raises(CaptureError, match="no frames"):
        run_temporal(load_capture(cap.manifest), tmp_path / "out", TemporalSettings(width=32), frames="5:6")


# ---- bad input: clear errors, counted repairs, nothing half-written ----

@pytest.fixture()
def small_capture(tmp_path, pano):
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 5), size=64, supersample=1)
    return cap, tmp_path


def _assert_untouched(out):
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}.partial-*"))


def test_missing_frame(small_capture):
    cap, tmp = small_capture
    os.unlink(tmp / "cap/probe/probe.0003.exr")
    with pytest.raises(FrameError, match="probe.0003.exr: frame not found"):
        run_temporal(load_capture(cap.manifest), tmp / "out", TemporalSettings(width=32))
    _assert_untouched(tmp / "out")


def test_mismatched_frame_size_leaves_previous_output(small_capture):
    cap, tmp = small_capture
    out = tmp / "out"
    run_temporal(load_capture(cap.manifest), out, TemporalSettings(width=32))
    before = (out / "temporal.usda").read_bytes()
    write_exr(tmp / "cap/probe/probe.0004.exr", np.ones((32, 48, 3), np.float32))
    with pytest.raises(FrameError, match=r"probe.0004.exr: frame is 48x32 but the sequence is 64x64"):
        run_temporal(load_capture(cap.manifest), out, TemporalSettings(width=32))
    assert (out / "temporal.usda").read_bytes() == before
    assert not list(tmp.glob(".out.partial-*"))


def test_truncated_exr(small_capture):
    cap, tmp = small_capture
    p = tmp / "cap/probe/probe.0002.exr"
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(FrameError, match="probe.0002.exr"):
        run_temporal(load_capture(cap.manifest), tmp / "out", TemporalSettings(width=32))
    _assert_untouched(tmp / "out")


def test_ball_outside_frame(small_capture):
    cap, tmp = small_capture
    data = json.loads(cap.manifest.read_text())
    data["probe"]["mirrorball"]["radius_px"] = 100
    cap.manifest.write_text(json.dumps(data))
    with pytest.raises(FrameError, match="does not fit in the 64x64 frame"):
        run_temporal(load_capture(cap.manifest), tmp / "out", TemporalSettings(width=32))


def test_nan_inf_negative_frames_are_repaired_and_counted(small_capture):
    cap, tmp = small_capture
    p = tmp / "cap/probe/probe.0002.exr"
    img = read_image(p)
    img[30:33, 30:33, 0] = np.nan
    img[10, 40] = np.inf
    img[40, 10, 2] = -np.inf
    img[20, 20] = -1.0
    write_exr(p, img)
    res = run_temporal(load_capture(cap.manifest), tmp / "out", TemporalSettings(width=32))
    assert res.pixel_report.as_dict() == {"nan": 9, "pos_inf": 3, "neg_inf": 1, "negative": 3}
    for r in res.results:
        assert np.all(np.isfinite(r.sh))
        t = read_image(tmp / "out/textures" / r.texture)
        assert np.all(np.isfinite(t)) and t.min() >= 0
    stage = Usd.Stage.Open(str(res.layer))
    prim = stage.GetPrimAtPath("/World/Lighting/ProbeDome")
    assert prim.GetAttribute("usdibl:pixelPolicy:repairedCount").Get() == 16
    with pytest.raises(FrameError, match="pixel policy 'reject'"):
        run_temporal(load_capture(cap.manifest), tmp / "out2", TemporalSettings(width=32, pixel_policy="reject"))
    _assert_untouched(tmp / "out2")


def test_all_black_and_constant_frames(tmp_path):
    for name, value in (("black", 0.0), ("const", 2.5)):
        pano = np.full((64, 128, 3), value, np.float32)
        cap = write_environment_capture(pano, tmp_path / name, frames=range(1, 3), size=64, supersample=1,
                                        reflectance=(1, 1, 1))
        res = run_temporal(load_capture(cap.manifest), tmp_path / f"{name}-out", TemporalSettings(width=32))
        for r in res.results:
            t = read_image(tmp_path / f"{name}-out/textures" / r.texture)
            # constant world: every texel (the filled cap too) equals it; SH is c00 = value sqrt(4 pi)
            np.testing.assert_allclose(t, value, rtol=2e-6, atol=1e-7)
            np.testing.assert_allclose(r.sh[0], value * np.sqrt(4 * np.pi), rtol=1e-3, atol=1e-9)
