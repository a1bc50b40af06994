"""Per-light tracking over a probe video (issue 15 part 2) against the time-varying truth.

The truth is :func:`usdibl_samples.lit_room_video.lit_room_video`: the analytic room with four
ceiling lights (key switches off and on, strip follows a dimmer ramp, lamp changes colour,
accent constant), a moving lat-long probe video (24 frames, 128 x 64, sensor noise gain 20 e-
per nit: 0.2-1 % per pixel at the lights), per-frame scale and colour in truth.json. The lights
given to the tracker are the true ones perturbed as an extraction would leave them (centre
+-2 cm, size +-5 %, radiance +2 %): the tracker must still measure within the issue's 3 %.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from usdibl.capture.frames import read_image
from usdibl.capture.manifest import load_capture
from usdibl.errors import CaptureError
from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_tracking import VARY_TOLERANCE, track_lights_in_frames

#: the issue's target for intensity tracks (relative, per frame); colour ratios likewise
TARGET = 0.03
#: the radiance error the perturbed lights carry (their static reference is 2 % high)
RADIANCE_BIAS = 1.02


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    from usdibl_samples.lit_room_video import lit_room_video
    from usdibl_samples.render import Sensor

    out = tmp_path_factory.mktemp("lit_room_video")
    _, cap = lit_room_video(out, frames=24, res=128, supersample=1, spatial=False, moving=True,
                            sensor=Sensor(gain=20.0), seed=3)
    truth = json.loads((cap.parent / "truth.json").read_text())
    capture = load_capture(cap)
    images = [read_image(p) for p in capture.probe.images]
    return capture, images, truth


def _lights(truth, seed: int = 1) -> list[AreaLight]:
    rng = np.random.default_rng(seed)
    out = []
    for rec in truth["lights"]:
        m = np.array(rec["world_from_light"], dtype=np.float64)
        m[:3, 3] += rng.uniform(-0.02, 0.02, 3) * [1.0, 0.0, 1.0]
        out.append(AreaLight(shape="rect", world_from_light=m, width=rec["width"] * rng.uniform(0.95, 1.05),
                             height=rec["height"] * rng.uniform(0.95, 1.05),
                             radiance=np.array(rec["radiance"]) * RADIANCE_BIAS, name=rec["name"]))
    return out


def _track(video, lights, **kw):
    capture, images, _ = video
    return track_lights_in_frames(lights, images, capture.probe.world_from_probe(), capture.probe.frames, **kw)


def test_tracked_intensity_and_colour_within_3_percent_every_frame(video):
    _, _, truth = video
    tracks = truth["light_tracks"]["lights"]
    for seed in (1, 2, 3):
        res = _track(video, _lights(truth, seed))
        assert not res.occlusion_tested
        for tr in res.tracks:
            want = np.array(tracks[tr.name]["scale"]) / RADIANCE_BIAS
            on = want > 0
            assert tr.measured.all(), tr.name
            rel = np.abs(tr.scale[on] - want[on]) / want[on]
            assert rel.max() < TARGET, (seed, tr.name, rel.max())
            assert np.all(np.abs(tr.scale[~on]) < TARGET), (seed, tr.name)  # a switched-off light reads ~0
            colour = np.array(tracks[tr.name]["colour"])
            assert np.abs(tr.colour[on] - colour[on]).max() < TARGET, (seed, tr.name)
        assert sorted(res.varying) == ["key", "lamp", "strip"]


def test_a_constant_light_is_not_time_sampled_and_a_changing_one_is(video):
    res = _track(video, _lights(video[2]))
    by = {t.name: t for t in res.tracks}
    assert not by["accent"].varies and by["accent"].max_change < VARY_TOLERANCE
    assert by["lamp"].varies and by["lamp"].max_change > 10 * VARY_TOLERANCE  # colour only
    assert np.ptp(by["lamp"].scale) < TARGET  # the lamp's intensity stays: its colour moves


def test_a_light_never_seen_is_flagged_and_not_sampled(video):
    lights = _lights(video[2])
    m = np.array(lights[0].world_from_light)
    m[:3, 2] *= -1.0  # emits up into the ceiling: no probe position sees its emitting side
    m[:3, 0] *= -1.0
    ghost = AreaLight(shape="rect", world_from_light=m, width=0.6, height=0.6, radiance=(100.0, 100.0, 100.0),
                      name="ghost")
    res = _track(video, lights + [ghost])
    g = res.tracks[-1]
    assert g.flags == ("never-visible",) and not g.measured.any() and not g.varies
    assert np.all(g.scale == 1.0)
    assert res.as_dict()["lights"]["ghost"]["hidden_frames"] == list(res.frames)


def test_hidden_frames_are_interpolated_and_flagged(video):
    capture, _, truth = video
    x = capture.probe.world_from_probe()[:, 0, 3]

    def occluded(origins, dirs, dist):  # a stand in front of the probe over the middle of the path
        return np.abs(origins[:, 0]) < 0.1

    res = _track(video, _lights(truth), occluded=occluded)
    assert res.occlusion_tested
    hidden = np.abs(x) < 0.1
    assert 2 <= hidden.sum() <= 8
    strip = next(t for t in res.tracks if t.name == "strip")
    assert np.array_equal(strip.measured, ~hidden) and strip.flags == ("hidden-frames",)
    want = np.array(truth["light_tracks"]["lights"]["strip"]["scale"]) / RADIANCE_BIAS
    # the dimmer ramp is linear there, so the interpolation recovers it
    assert np.abs(strip.scale[hidden] - want[hidden]).max() < TARGET * want[hidden].min()


def test_frames_and_poses_must_agree(video):
    capture, images, truth = video
    with pytest.raises(CaptureError, match="poses"):
        track_lights_in_frames(_lights(truth), images[:3], capture.probe.world_from_probe()[:2])


def _fake_spatial_out(out: Path, lights: list[AreaLight]) -> Path:
    """A spatial output holding only lights.usda (the lights as the stage writes them) and a
    spatial.usda that sublayers it: what track_lights reads."""
    from pxr import Usd

    from usdibl.io.images import write_exr
    from usdibl.usd.lights_layer import encode_light, write_lights_layer
    from usdibl.usd.stage import Provenance

    (out / "lights").mkdir(parents=True)
    specs = []
    for i, light in enumerate(lights, start=1):
        tex = np.broadcast_to(np.asarray(light.radiance, np.float32), (4, 4, 3)).copy()
        spec, pixels = encode_light(light, f"./lights/Light_{i}.exr", "normalized", texture=tex)
        write_exr(out / "lights" / f"Light_{i}.exr", pixels)
        specs.append(spec)
    write_lights_layer(out / "lights.usda", specs, Provenance(command="test"))
    stage = Usd.Stage.CreateNew(str(out / "spatial.usda"))
    stage.GetRootLayer().subLayerPaths = ["./lights.usda"]
    stage.GetRootLayer().Save()
    return out


def test_track_lights_writes_held_time_samples_read_back_with_pxr(video, tmp_path):
    from pxr import Usd, UsdLux

    from usdibl.usd.light_tracks import TRACK_KEY, track_lights

    capture, _, truth = video
    out = _fake_spatial_out(tmp_path / "spatial_out", _lights(truth))
    res, entry = track_lights(out, capture.path)
    assert entry.name == "spatiotemporal.usda" and (out / "tracks.usda").is_file()
    stage = Usd.Stage.Open(str(entry))
    frames = list(capture.probe.frames)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (frames[0], frames[-1])
    prov = Usd.Stage.Open(str(out / "tracks.usda")).GetRootLayer().customLayerData["usdibl"]
    assert prov["inputs"][str(capture.path)].startswith("sha256:") and prov["decisions"]["tolerance"] == 0.01
    tracks = truth["light_tracks"]["lights"]
    for i, tr in enumerate(res.tracks, start=1):
        prim = stage.GetPrimAtPath(f"/World/Lighting/Extracted/Light_{i}")
        name = truth["lights"][i - 1]["name"]
        api = UsdLux.LightAPI(prim)
        assert prim.GetCustomDataByKey(TRACK_KEY)["varies"] == tr.varies
        ia, ca = api.GetIntensityAttr(), api.GetColorAttr()
        if not tr.varies:
            assert ia.GetNumTimeSamples() == 0 and ca.GetNumTimeSamples() == 0, name
            continue
        assert ia.GetNumTimeSamples() == 2 * len(frames) - 1  # each frame + its closing hold sample
        scale = np.array(tracks[name]["scale"])
        colour = np.array(tracks[name]["colour"])
        base = np.array(tracks[name]["base_radiance"])
        lum = np.array([0.2126, 0.7152, 0.0722])
        for k, f in enumerate(frames):
            for t in (f, f + 0.5):  # held through the frame
                rgb = ia.Get(t) * np.array(ca.Get(t))
                want = base * scale[k] * colour[k]
                if scale[k] > 0:
                    assert abs(rgb @ lum / (want @ lum) - 1.0) < TARGET, (name, f, t)
                    assert np.abs(rgb / want - 1.0).max() < 2 * TARGET, (name, f, t)
                else:
                    assert rgb @ lum < TARGET * (base @ lum)
    assert sorted(truth["lights"][i]["name"] for i in range(4) if res.tracks[i].varies) == ["key", "lamp", "strip"]


def test_track_lights_refuses_a_capture_in_another_world_frame(video, tmp_path):
    from usdibl.usd.light_tracks import track_lights

    capture, _, truth = video
    lights = _lights(truth)
    moved = []
    for light in lights:  # the same lights 10 m away: the video sees none of them
        m = np.array(light.world_from_light)
        m[:3, 3] += [10.0, 0.0, 0.0]
        moved.append(AreaLight(shape="rect", world_from_light=m, width=light.width, height=light.height,
                               radiance=light.radiance, name=light.name))
    out = _fake_spatial_out(tmp_path / "spatial_out", moved)
    with pytest.raises(CaptureError, match="world frame and units"):
        track_lights(out, capture.path)
    assert not (out / "tracks.usda").exists()


def _panel(x: float, y: tuple[float, float], z: tuple[float, float]) -> np.ndarray:
    """Two world triangles of the rectangle x = const, y0..y1, z0..z1."""
    (y0, y1), (z0, z1) = y, z
    c = np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]])
    return np.stack([c[[0, 1, 2]], c[[0, 2, 3]]])


def test_mesh_occluder_blocks_before_the_light_and_keeps_the_margin():
    from usdibl.spatial.light_tracking import OCCLUSION_MARGIN_M, mesh_occluder

    occ = mesh_occluder(_panel(1.0, (-1.0, 1.0), (-1.0, 1.0)))
    o = np.zeros((4, 3))
    d = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    dist = np.array([3.0, 1.0 + 0.5 * OCCLUSION_MARGIN_M, 3.0, 0.5])
    # through the panel; the panel just behind the margin (a ceiling the light hangs from); a ray
    # missing it; a light in front of the panel
    assert occ(o, d, dist).tolist() == [True, False, False, False]


def test_reconstructed_geometry_hides_a_light_from_part_of_the_path(video):
    from usdibl.spatial.light_tracking import mesh_occluder

    _, _, truth = video
    # a panel between the key light and the late probe positions of the path
    res = _track(video, _lights(truth), occluded=mesh_occluder(_panel(-0.5, (2.2, 2.6), (-0.5, 0.2))))
    by = {t.name: t for t in res.tracks}
    key = by["key"]
    hidden = key.hidden_frames
    assert 2 <= hidden.size <= 16 and key.flags == ("hidden-frames",)
    assert np.array_equal(hidden, np.arange(24 - hidden.size, 24))  # the end of the path: held
    want = np.array(truth["light_tracks"]["lights"]["key"]["scale"]) / RADIANCE_BIAS
    on = want > 0
    assert np.abs(key.scale[on] - want[on]).max() < TARGET * want[on].min()
    assert all(by[n].measured.all() for n in ("strip", "lamp", "accent"))


def test_track_lights_takes_the_spatial_outputs_geometry_as_occluder(video, tmp_path):
    from pxr import Usd, UsdGeom

    from usdibl.usd.light_tracks import track_lights

    capture, _, truth = video
    out = _fake_spatial_out(tmp_path / "spatial_out", _lights(truth))
    stage = Usd.Stage.CreateNew(str(out / "geometry.usdc"))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Geometry/panel")
    tri = _panel(-0.5, (2.2, 2.6), (-0.5, 0.2))
    mesh.CreatePointsAttr([tuple(map(float, p)) for p in (tri[0, 0], tri[0, 1], tri[0, 2], tri[1, 2])])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    res, _ = track_lights(out, capture.path)
    assert res.occlusion_tested
    assert res.tracks[0].hidden_frames.tolist() == [18, 19, 20, 21, 22, 23]  # Light_1 is the key light
    assert all(t.measured.all() for t in res.tracks[1:])


def test_usdibl_spatial_temporal_writes_the_joined_layer(video, tmp_path, monkeypatch, capsys):
    """The CLI path: run_spatial stubbed (its own tests cover it) by a spatial output holding the
    lights; --temporal then tracks them and names the lights that vary."""
    from types import SimpleNamespace

    import usdibl.spatial.spatial_stage as stage_mod
    from usdibl.cli.app import main

    capture, _, truth = video
    out = _fake_spatial_out(tmp_path / "out", _lights(truth))

    def fake_run_spatial(cap, out_dir, settings, **kw):
        return SimpleNamespace(summary="spatial stubbed", out=Path(out_dir), layer=Path(out_dir) / "spatial.usda",
                               lights=(), textures={}, report={}, wall_seconds=0.0)

    monkeypatch.setattr(stage_mod, "run_spatial", fake_run_spatial)
    code = main(["spatial", str(capture.path), "-o", str(out), "--temporal", str(capture.path), "--surfaces",
                 "emissive"])
    printed = capsys.readouterr().out
    assert code == 0
    assert "spatiotemporal.usda" in printed and "lights that vary: Light_1, Light_2, Light_3" in printed
    assert (out / "spatiotemporal.usda").is_file() and (out / "tracks.usda").is_file()
    # emissive surfaces under lights that vary: a summary line and the flag in the layer
    assert "warning: lights Light_1, Light_2, Light_3 vary over the take" in printed
    from usdibl.usd.light_tracks import EMISSIVE_UNDER_CHANGE, read_tracks

    flags = {u["prim"]: u["flags"] for u in read_tracks(out)["unsure"]}
    assert flags["/World/Geometry"] == [EMISSIVE_UNDER_CHANGE]


def test_a_take_in_centimetres_is_brought_to_the_lights_units(video, tmp_path):
    """The same take declared in cm (poses x 100, metersPerUnit 0.01): the tracks are the same."""
    from usdibl.usd.light_tracks import track_lights

    capture, _, truth = video
    manifest = json.loads(capture.path.read_text())
    manifest["meters_per_unit"] = 0.01
    for p in manifest["probe"]["poses"]:
        for row in p["world_from_probe"][:3]:
            row[3] *= 100.0
    manifest["probe"]["images"] = str(capture.path.parent / manifest["probe"]["images"])
    cm = tmp_path / "take_cm" / "capture.json"
    cm.parent.mkdir()
    cm.write_text(json.dumps(manifest))
    out = _fake_spatial_out(tmp_path / "spatial_out", _lights(truth))
    metres, _ = track_lights(out, capture.path)
    centimetres, _ = track_lights(out, cm)
    for a, b in zip(metres.tracks, centimetres.tracks):
        assert np.allclose(a.scale, b.scale, rtol=1e-6) and a.varies == b.varies


@pytest.mark.parametrize("shape", ["disk", "sphere"])
def test_disk_and_sphere_lights_are_tracked(shape):
    """A lat-long of a dark world with one round light of radiance L x scale_k (exact, 9 sub-pixel
    samples a pixel): the tracker recovers scale_k; pixels on the rim are partial and left out."""
    from usdibl.probe.latlong import latlong_to_world
    from usdibl.spatial.light_tracking import _light_hits

    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)  # local Z = -Y: emits up
    m[:3, 3] = [0.3, -1.5, 0.2]  # below the probe, facing it
    light = AreaLight(shape=shape, world_from_light=m, radius=0.3, radiance=np.array([200.0, 100.0, 50.0]),
                      name=shape)
    w, h, s = 128, 64, 3
    k = (np.arange(s) + 0.5) / s
    u = (np.arange(w)[None, :, None, None] + k[None, None, None, :]) / w
    v = (np.arange(h)[:, None, None, None] + k[None, None, :, None]) / h
    u, v = np.broadcast_arrays(u, v)
    hit, _, _ = _light_hits(light, np.zeros(3), latlong_to_world(u, v).reshape(-1, 3), 0.0)
    cover = hit.reshape(h, w, s * s).mean(axis=2)
    scales = np.array([1.0, 0.5, 0.0, 0.8])
    images = [(cover[..., None] * light.radiance * sc).astype(np.float32) for sc in scales]
    res = track_lights_in_frames([light], images, np.tile(np.eye(4), (4, 1, 1)))
    tr = res.tracks[0]
    assert tr.measured.all() and tr.varies
    assert np.allclose(tr.scale, scales, atol=1e-6) and np.allclose(tr.colour[scales > 0], 1.0, atol=1e-6)


class _Blinding(list):
    """Frames whose occluder blocks every ray in the frames of ``blind`` (a crew member in front
    of the probe): ``occluded`` reads the frame being measured."""

    def __init__(self, images, blind):
        super().__init__(images)
        self.blind, self.current = set(blind), 0

    def __getitem__(self, k):
        self.current = k
        return list.__getitem__(self, k)

    def occluded(self, origins, dirs, dist):
        return np.full(len(dist), self.current in self.blind)


def test_frames_that_see_no_light_are_flagged_per_frame(video):
    capture, images, truth = video
    frames = _Blinding(images, {10, 11, 12})  # mid dimmer ramp (linear over frames 6-17)
    res = track_lights_in_frames(_lights(truth), frames, capture.probe.world_from_probe(), capture.probe.frames,
                                 occluded=frames.occluded)
    want = [capture.probe.frames[k] for k in (10, 11, 12)]
    assert res.frames_without_light == want and res.as_dict()["frames_without_light"] == want
    assert all(t.hidden_frames.tolist() == [10, 11, 12] and "hidden-frames" in t.flags for t in res.tracks)
    # the dimmer is linear there: interpolated within the target
    strip = next(t for t in res.tracks if t.name == "strip")
    scale = np.array(truth["light_tracks"]["lights"]["strip"]["scale"]) / RADIANCE_BIAS
    assert np.abs(strip.scale[10:13] - scale[10:13]).max() < TARGET


def test_a_light_never_seen_is_warned_and_flagged_in_the_layer(video, tmp_path, caplog):
    from pxr import Usd, UsdLux

    from usdibl.usd.light_tracks import read_tracks, track_lights

    capture, _, truth = video
    lights = _lights(truth)
    m = np.array(lights[3].world_from_light)
    m[:3, 2] *= -1.0  # the accent turned to face the ceiling: the probe never sees its emitting side
    m[:3, 0] *= -1.0
    lights[3] = AreaLight(shape="rect", world_from_light=m, width=lights[3].width, height=lights[3].height,
                          radiance=lights[3].radiance, name=lights[3].name)
    out = _fake_spatial_out(tmp_path / "out", lights)
    with caplog.at_level("WARNING"):
        res, entry = track_lights(out, capture.path, surfaces="reflectance")
    assert res.tracks[3].flags == ("never-visible",)
    assert any("never seen in the take" in r.getMessage() and "Light_4" in r.getMessage() for r in caplog.records)
    stage = Usd.Stage.Open(str(entry))
    prim = stage.GetPrimAtPath("/World/Lighting/Extracted/Light_4")
    assert list(prim.GetAttribute("usdibl:unsure").Get()) == ["never_seen_in_take"]
    assert UsdLux.LightAPI(prim).GetIntensityAttr().GetNumTimeSamples() == 0
    summary = read_tracks(out)
    assert summary["lights"]["/World/Lighting/Extracted/Light_4"]["flags"] == ["never-visible"]
    assert summary["lights"]["/World/Lighting/Extracted/Light_1"]["varies"]
    assert not any(u["prim"] == "/World/Geometry" for u in summary["unsure"])  # reflectance surfaces: no warning


def test_a_take_whose_units_are_not_declared_is_refused(video, tmp_path):
    """The take's poses in centimetres but declared in metres (a unit slip): from 140 m up the
    lights are specks no pixel is wholly inside, or land on walls; the numbers say so."""
    from usdibl.usd.light_tracks import track_lights

    capture, _, truth = video
    manifest = json.loads(capture.path.read_text())
    for p in manifest["probe"]["poses"]:
        for row in p["world_from_probe"][:3]:
            row[3] *= 100.0
    manifest["probe"]["images"] = str(capture.path.parent / manifest["probe"]["images"])
    slip = tmp_path / "take_slip" / "capture.json"
    slip.parent.mkdir()
    slip.write_text(json.dumps(manifest))
    out = _fake_spatial_out(tmp_path / "spatial_out", _lights(truth))
    with pytest.raises(CaptureError, match="world frame and units"):
        track_lights(out, slip)
    assert not (out / "tracks.usda").exists()


def test_a_light_dark_in_every_frame_is_flagged(video):
    """A light whose pixels read under 5 % of its radiance all take (its static radiance 40x the
    frame's: a light switched off throughout, or the take's world frame puts it on a wall)."""
    from usdibl.spatial.light_tracking import FRAME_MISMATCH_SCALE

    lights = _lights(video[2])
    lights[3] = AreaLight(shape="rect", world_from_light=lights[3].world_from_light, width=lights[3].width,
                          height=lights[3].height, radiance=np.asarray(lights[3].radiance) * 40.0,
                          name=lights[3].name)
    res = _track(video, lights)
    acc = res.tracks[3]
    assert acc.measured.all() and acc.scale.max() < FRAME_MISMATCH_SCALE and "dark-throughout" in acc.flags
    assert all("dark-throughout" not in t.flags for t in res.tracks[:3])


def test_a_light_steady_at_another_level_gets_one_value_and_no_time_samples(video, tmp_path):
    """The accent's static radiance twice what the take sees (dimmed to half for the whole take):
    it does not vary, so no time samples, but its one value is authored (the take's level)."""
    from pxr import Usd, UsdLux

    from usdibl.usd.light_tracks import light_base_radiometry, track_lights

    capture, _, truth = video
    lights = _lights(truth)
    lights[3] = AreaLight(shape="rect", world_from_light=lights[3].world_from_light, width=lights[3].width,
                          height=lights[3].height, radiance=np.asarray(lights[3].radiance) * 2.0, name=lights[3].name)
    out = _fake_spatial_out(tmp_path / "out", lights)
    base = light_base_radiometry(out / "lights.usda", "/World/Lighting/Extracted/Light_4")
    res, entry = track_lights(out, capture.path, surfaces="reflectance")
    acc = res.tracks[3]
    want = 0.5 / RADIANCE_BIAS
    assert not acc.varies and acc.steady_offset and abs(acc.steady_scale / want - 1) < TARGET
    stage = Usd.Stage.Open(str(entry))
    api = UsdLux.LightAPI(stage.GetPrimAtPath("/World/Lighting/Extracted/Light_4"))
    assert api.GetIntensityAttr().GetNumTimeSamples() == 0
    assert abs(api.GetIntensityAttr().Get() / (base[0] * want) - 1) < TARGET
    # a light at its static level keeps the static value: nothing authored
    lights2 = _lights(truth)
    lights2[3] = AreaLight(shape="rect", world_from_light=lights2[3].world_from_light, width=lights2[3].width,
                           height=lights2[3].height, radiance=np.asarray(lights2[3].radiance) / RADIANCE_BIAS,
                           name=lights2[3].name)
    res2 = _track(video, lights2)
    assert not res2.tracks[3].varies and not res2.tracks[3].steady_offset


def test_a_light_too_small_in_the_frame_is_read_from_its_partly_covered_pixels(tmp_path):
    # 32 x 16 frames of the moving probe (8 x 8 sub-pixel rays a pixel: its footprint's mean, as a
    # camera's): the strip covers no pixel inside its inset shape, so before it was never seen;
    # its partly covered pixels, less the surround they blend in, track the dimmer ramp
    from usdibl_samples.lit_room_video import lit_room_video

    _, cap = lit_room_video(tmp_path, frames=8, res=32, supersample=8, spatial=False, moving=True, seed=3)
    truth = json.loads((cap.parent / "truth.json").read_text())
    capture = load_capture(cap)
    lights = [AreaLight(shape="rect", world_from_light=np.array(rec["world_from_light"], np.float64),
                        width=rec["width"], height=rec["height"], radiance=np.array(rec["radiance"]), name=rec["name"])
              for rec in truth["lights"]]
    res = track_lights_in_frames(lights, [read_image(p) for p in capture.probe.images],
                                 capture.probe.world_from_probe(), capture.probe.frames)
    strip = next(t for t in res.tracks if t.name == "strip")
    assert "partly-covered" in strip.flags and strip.measured.sum() >= 6, (strip.flags, strip.measured.sum())
    want = np.array(truth["light_tracks"]["lights"]["strip"]["scale"])
    m = strip.measured
    assert np.abs(strip.scale[m] - want[m]).max() < TARGET, (strip.scale[m], want[m])
    assert strip.varies and not strip.steady_offset


@pytest.mark.parametrize("height_factor", [0.93, 1.07])
def test_a_partly_covered_lights_level_carries_no_more_than_its_shapes_area_error(tmp_path, height_factor):
    # the take family's extracted strips are 7 % short or long across (docs/tracking.md, seventh
    # session): read only from partly covered pixels, the level then lies between the radiance
    # ratio and the power ratio (1 / area factor); it must not exceed the area error by more than
    # the pixels' own 1.5 % (dividing each pixel by its coverage, the estimator before, amplified
    # the shape's error on the pixels the light barely covers), and the changes stay right
    from usdibl_samples.lit_room_video import lit_room_video

    _, cap = lit_room_video(tmp_path, frames=8, res=32, supersample=8, spatial=False, moving=True, seed=3)
    truth = json.loads((cap.parent / "truth.json").read_text())
    capture = load_capture(cap)
    lights = [AreaLight(shape="rect", world_from_light=np.array(rec["world_from_light"], np.float64),
                        width=rec["width"], height=rec["height"] * height_factor, radiance=np.array(rec["radiance"]),
                        name=rec["name"]) for rec in truth["lights"]]
    res = track_lights_in_frames(lights, [read_image(p) for p in capture.probe.images],
                                 capture.probe.world_from_probe(), capture.probe.frames)
    strip = next(t for t in res.tracks if t.name == "strip")
    m = strip.measured
    assert "partly-covered" in strip.flags and m.sum() >= 6
    level = strip.scale[m] / np.array(truth["light_tracks"]["lights"]["strip"]["scale"])[m]
    area_error = abs(1.0 / height_factor - 1.0)
    assert np.abs(level - 1.0).max() < area_error + 0.015, (level, area_error)
    # on the side of the power ratio: a short shape reads high, a long one low
    assert np.all(np.sign(level - 1.0) == np.sign(1.0 / height_factor - 1.0)), level
