"""The far field over the take in the joined model (issue 15 part 2), against the interreflecting
take of :func:`usdibl_samples.lit_room_video.lit_room_video`: the sky behind its window dims to
0.4 during the take (``far_field_track`` in truth.json, a global scale of the far field).

The spatial output is built by hand from the truth (the lights as the stage writes them, the far
field the room's own panorama masked to the window's half-space, the window as the opening), so
this tests the tracking and the layer, not the spatial stage's fit.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from usdibl.capture.frames import read_image
from usdibl.capture.manifest import load_capture
from usdibl.probe.latlong import latlong_solid_angles
from usdibl.spatial.farfield import escape_mask
from usdibl.spatial.light import AreaLight

#: the issue's tracking target, for the far field's per-frame mean radiance
TARGET = 0.03
DOME_W = 64
LUMA = np.array([0.2126, 0.7152, 0.0722])


def _take(out: Path, truth: str, supersample: int = 2) -> tuple[Path, dict]:
    from usdibl_samples.lit_room_video import lit_room_video

    _, cap = lit_room_video(out, frames=8, res=128, spatial=False, supersample=supersample, texels_per_m=16.0,
                            truth=truth, spp=8)
    return cap, json.loads((cap.parent / "truth.json").read_text())


@pytest.fixture(scope="module")
def cloudy(tmp_path_factory):
    return _take(tmp_path_factory.mktemp("take_ir"), "interreflecting")


def _texel_means(pano: np.ndarray) -> np.ndarray:
    """The panorama averaged over each dome texel (blocks of its pixels: a static dome is the
    mean of the samples in each texel)."""
    f = pano.shape[1] // DOME_W
    return pano.reshape(DOME_W // 2, f, DOME_W, f, 3).mean(axis=(1, 3))


def _spatial_out(out: Path, cap: Path, truth: dict, sky: float = 1.0) -> tuple[Path, float]:
    """lights.usda (the true lights), farfield.usda (the room's panorama through the window's
    half-space, its mask in the confidence texture, the window as the portal); returns the
    folder and the static dome's mean radiance over the mask."""
    from usdibl.io.images import write_exr
    from usdibl.spatial.reprojection.texture_files import write_surface_texture
    from usdibl.usd.lights_layer import encode_light, write_lights_layer
    from usdibl.usd.spatial_layer import write_farfield_layer
    from usdibl.usd.stage import Provenance

    (out / "lights").mkdir(parents=True)
    specs = []
    for i, rec in enumerate(truth["lights"], start=1):
        light = AreaLight(shape="rect", world_from_light=np.array(rec["world_from_light"]), width=rec["width"],
                          height=rec["height"], radiance=np.array(rec["radiance"]), name=rec["name"])
        tex = np.broadcast_to(np.asarray(light.radiance, np.float32), (4, 4, 3)).copy()
        spec, pixels = encode_light(light, f"./lights/Light_{i}.exr", "normalized", texture=tex)
        write_exr(out / "lights" / f"Light_{i}.exr", pixels)
        specs.append(spec)
    write_lights_layer(out / "lights.usda", specs, Provenance(command="test"))
    win = truth["windows"][0]
    opening = {"corners": np.array(win["corners"]), "normal_out": -np.array(win["normal"])}
    mask = escape_mask(DOME_W, [opening])
    pano = read_image(cap.parent / truth["far_field"]["file"])
    dome = (_texel_means(pano) * sky * mask[..., None]).astype(np.float32)
    write_surface_texture(out / "textures" / "farfield.exr", dome)
    conf = np.stack([mask.astype(np.float32)] * 3, axis=-1)  # count, mask, observed
    write_surface_texture(out / "textures" / "farfield.confidence.exr", conf, channel_names=("count", "mask", "observed"))
    write_farfield_layer(out / "farfield.usda", "./textures/farfield.exr", [opening], Provenance(command="test"),
                         confidence="./textures/farfield.confidence.exr")
    sa = np.broadcast_to(latlong_solid_angles(DOME_W, DOME_W // 2).reshape(DOME_W // 2, -1), mask.shape) * mask
    return out, float(((dome.astype(np.float64) @ LUMA) * sa).sum() / sa.sum())


def test_the_far_field_dims_with_the_cloud_and_is_time_sampled(cloudy, tmp_path):
    from pxr import Sdf, Usd

    from usdibl.usd.light_tracks import FAR_FIELD_TRACK_KEY, read_tracks, track_lights

    cap, truth = cloudy
    out, static_mean = _spatial_out(tmp_path / "out", cap, truth)
    res, entry = track_lights(out, cap, surfaces="reflectance")
    ff = res.far_field
    scale = np.array(truth["far_field_track"]["scale"])
    assert ff is not None and ff.measured.all() and ff.varies
    err = np.abs(ff.mean_radiance / (static_mean * scale) - 1)
    assert err.max() < TARGET, err
    # held: one texture per change (1.0 x 4 frames, 0.83, 0.49, then 0.4 twice)
    assert [s[0] for s in ff.segments] == [1001, 1005, 1006, 1007]
    stage = Usd.Stage.Open(str(entry))
    attr = stage.GetPrimAtPath("/World/Lighting/FarField").GetAttribute("inputs:texture:file")
    assert attr.GetTimeSamples() == [1001.0, 1005.0, 1006.0, 1007.0]
    for f, k in ((1001.5, 0), (1004.0, 0), (1006.5, 5), (1008.0, 6)):
        path = attr.Get(Usd.TimeCode(f)).resolvedPath
        img = read_image(path)
        assert img.dtype == np.float32 and Path(path).name == f"farfield.{1001 + k if f >= 1005 else 1001}.exr"
    assert json.loads(stage.GetPrimAtPath("/World/Lighting/FarField").GetCustomDataByKey(FAR_FIELD_TRACK_KEY))["varies"]
    summary = read_tracks(out)
    assert summary["far_field"]["varies"] and summary["far_field"]["segments"][0] == [1001, 1004]
    assert not any(u["flags"] == ["emission_kept_under_changing_lights"] for u in summary["unsure"])
    assert isinstance(attr.Get(Usd.TimeCode(1001)), Sdf.AssetPath)


def test_a_steady_far_field_gets_no_time_samples_and_emissive_surfaces_are_flagged(tmp_path):
    from pxr import Usd

    from usdibl.usd.light_tracks import EMISSIVE_UNDER_CHANGE, read_tracks, track_lights

    # the analytic room: its sky stays; 4 x 4 point samples a pixel (the path-traced take's 8
    # paths of 2 x 2 sub-pixels anti-alias the courtyard about as well)
    cap, truth = _take(tmp_path / "take", "emissive", supersample=4)
    out, static_mean = _spatial_out(tmp_path / "out", cap, truth)
    res, entry = track_lights(out, cap, surfaces="emissive")
    ff = res.far_field
    assert ff is not None and not ff.varies and ff.domes == {}
    assert np.abs(ff.mean_radiance / static_mean - 1).max() < TARGET
    stage = Usd.Stage.Open(str(entry))
    assert stage.GetPrimAtPath("/World/Lighting/FarField").GetAttribute("inputs:texture:file").GetNumTimeSamples() == 0
    assert not list((out / "textures").glob("farfield.1*.exr")) and ff.steady_dome is None
    # the static capture's sky twice the take's (an overcast take): one texture at the take's level
    out2, mean2 = _spatial_out(tmp_path / "out2", cap, truth, sky=2.0)
    res2, entry2 = track_lights(out2, cap, surfaces="reflectance")
    assert not res2.far_field.varies and res2.far_field.steady_dome is not None
    stage2 = Usd.Stage.Open(str(entry2))
    attr = stage2.GetPrimAtPath("/World/Lighting/FarField").GetAttribute("inputs:texture:file")
    assert attr.GetNumTimeSamples() == 0 and Path(attr.Get().resolvedPath).name == "farfield.take.exr"
    img = read_image(attr.Get().resolvedPath)
    sa = np.broadcast_to(latlong_solid_angles(DOME_W, DOME_W // 2).reshape(DOME_W // 2, -1), img.shape[:2])
    win = truth["windows"][0]
    mask = escape_mask(DOME_W, [{"normal_out": -np.array(win["normal"])}])
    m = img.astype(np.float64) @ LUMA
    assert abs(float((m * sa * mask).sum() / (sa * mask).sum()) / (mean2 / 2) - 1) < TARGET
    flags = {u["prim"]: u["flags"] for u in read_tracks(out)["unsure"]}
    assert flags["/World/Geometry"] == [EMISSIVE_UNDER_CHANGE]
    geom = stage.GetPrimAtPath("/World/Geometry")
    assert "Light_1" in geom.GetAttribute("usdibl:unsure:reason").Get()  # the key light varies


def test_usdibl_analyze_take_spatial_reports_which_lights_vary(cloudy, tmp_path, capsys):
    """``usdibl analyze TAKE --spatial OUT`` (text and --json): per light varies, intensity range,
    hidden frames; the far field; nothing written into OUT."""
    from usdibl.cli.app import main

    cap, truth = cloudy
    out, _ = _spatial_out(tmp_path / "out", cap, truth)
    before = sorted(p.name for p in out.rglob("*"))
    assert main(["analyze", str(cap), "--spatial", str(out), "--width", "32", "--max-order", "2", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.rglob("*")) == before  # nothing written
    assert "dome" in rep and "sh_order" in rep  # the take's own analysis
    sp = rep["spatial"]
    names = [r["name"] for r in truth["lights"]]  # Light_1 .. Light_4 are key, strip, lamp, accent
    tracks = truth["light_tracks"]["lights"]
    for i, name in enumerate(names, start=1):
        r = sp["lights"][f"Light_{i}"]
        want = np.array(tracks[name]["scale"])
        assert r["varies"] == (tracks[name]["role"] != "constant"), name
        assert r["hidden_frames"] == [] and r["flags"] == []
        lo, hi = r["intensity_range"]
        assert abs(hi - want.max()) < TARGET * want.max() and abs(lo - want.min()) < TARGET * max(want.max(), 1.0)
    assert sp["varying"] == ["Light_1", "Light_2", "Light_3"] and sp["frames_without_light"] == []
    ff = sp["far_field"]
    assert ff["varies"] and ff["unseen_frames"] == [] and len(ff["segments"]) == 4
    assert abs(ff["mean_radiance_range"][0] / ff["mean_radiance_range"][1] - min(truth["far_field_track"]["scale"])) < TARGET
    assert main(["analyze", str(cap), "--spatial", str(out), "--width", "32", "--max-order", "2"]) == 0
    text = capsys.readouterr().out
    assert "3 of 4 vary" in text and "Light_4: steady" in text and "far field: varies" in text


def test_a_far_field_the_take_never_sees_is_flagged_in_the_layer(cloudy, tmp_path, caplog):
    """The output's geometry.usdc holds a panel in front of the window: no frame sees the far
    field; it keeps the static dome, is flagged never-seen (customData and UsdIblUnsureAPI) and
    warned."""
    from pxr import Usd, UsdGeom

    from usdibl.usd.light_tracks import read_tracks, track_lights

    cap, truth = cloudy
    out, _ = _spatial_out(tmp_path / "out", cap, truth)
    stage = Usd.Stage.CreateNew(str(out / "geometry.usdc"))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Geometry/panel")  # x = 2.5, covering the window's view
    mesh.CreatePointsAttr([(2.5, 0.5, -1.0), (2.5, 2.7, -1.0), (2.5, 2.7, 2.0), (2.5, 0.5, 2.0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    with caplog.at_level("WARNING"):
        res, entry = track_lights(out, cap, surfaces="reflectance")
    ff = res.far_field
    assert ff.flags == ("never-seen",) and not ff.varies and not ff.measured.any()
    assert any("far field: never-seen" in r.getMessage() for r in caplog.records)
    flags = {u["prim"]: u["flags"] for u in read_tracks(out)["unsure"]}
    assert flags["/World/Lighting/FarField"] == ["far_field_unseen_in_take"]
    joined = Usd.Stage.Open(str(entry))
    assert joined.GetPrimAtPath("/World/Lighting/FarField").GetAttribute("inputs:texture:file").GetNumTimeSamples() == 0
