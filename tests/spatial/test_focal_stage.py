"""The focal stage end to end (capture -> OUT/volume.vdb, volume.usda, lights.usda, lights/*.exr),
the lights-layer writer, and the ``focal`` / ``focal-surface`` commands."""
from __future__ import annotations

import json

import math
import time
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdVol

from usdibl.capture.frames import read_image, write_exr
from usdibl.capture.manifest import load_capture
from usdibl.cli.focal import main
from usdibl.errors import FrameError, SettingsError, StageError
from usdibl.spatial.focal_stage import FocalSettings, run_focal
from usdibl.spatial.focal_sweep import focal_sweep
from usdibl.spatial.focal_volume import GridSpec, build_focal_volume, focal_surface_plane, read_focal_volume_vdb
from usdibl.spatial.light import AreaLight
from usdibl.usd.lights_layer import define_extracted_light, write_lights_layer
from usdibl.usd.stage import Provenance, new_stage
from usdibl.usd.validate import validate_stage

LUM = np.array([0.2126, 0.7152, 0.0722])


def room_capture(tmp_path_factory, name: str, **kw) -> Path:
    """A spatial capture of the sample room (3 x 3 x 3 lat-longs 256 x 128), made once per session."""
    from usdibl_samples import captures

    out = tmp_path_factory.getbasetemp() / f"room_spatial_{name}"
    if not (out / "capture.json").is_file():
        captures.spatial(out, res=256, **kw)
    return out


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    return room_capture(tmp_path_factory, "clean")


@pytest.fixture(scope="module")
def run(capture_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("focal") / "OUT"
    t = time.perf_counter()
    result = run_focal(load_capture(capture_dir), out, FocalSettings(threads=2), command="usdibl focal test")
    print(f"\nrun_focal: {time.perf_counter() - t:.2f} s {dict((k, round(v, 2)) for k, v in result.timings.items())}")
    return result


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_outputs_and_vdb_read_back(run):
    out = run.out
    assert sorted(p.name for p in out.iterdir()) == [".usdibl-output.json", "lights", "lights.usda", "preview.png",
                                                    "volume.usda", "volume.vdb"]
    assert sorted(p.name for p in (out / "lights").iterdir()) == ["Light_1.exr", "Light_2.exr"]
    vol = read_focal_volume_vdb(out / "volume.vdb")
    assert len(vol) == run.voxels and vol.grid == run.grid
    assert vol.stats["rays_traced"] == run.sample_count == 27 * 256 * 128
    assert run.grid.voxel_size == pytest.approx(2 * math.pi * 2.0 / 256)       # footprint at 2 m
    assert "2 light(s)" in run.summary and str(out) in run.summary
    # how the light threshold was chosen travels with every light (issue 12: no silent constant)
    lights_stage = Usd.Stage.Open(str(out / "lights.usda"))
    light = lights_stage.GetPrimAtPath("/World/Lighting/Extracted/Light_1")
    words = light.GetAttribute("usdibl:light:thresholdProvenance").Get()
    assert words and "nits" in words, words
    assert not list(out.parent.glob(".OUT.partial-*"))


def test_layers_validate(run):
    for name in ("volume.usda", "lights.usda"):
        stage = Usd.Stage.Open(str(run.out / name))
        errors = [i for i in validate_stage(stage) if i.severity == "Error"]
        assert errors == [], errors
        assert stage.GetDefaultPrim().GetPath() == "/World"
        layer = stage.GetRootLayer()
        assert "usdibl" in layer.customLayerData and stage.HasAuthoredMetadata("metersPerUnit")
    stage = Usd.Stage.Open(str(run.out / "volume.usda"))
    vol = UsdVol.Volume(stage.GetPrimAtPath("/World/FocalVolume"))
    assert set(vol.GetFieldPaths()) == {"radiance", "count", "variance", "log_luminance_variance"}
    field = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(vol.GetFieldPath("radiance")))
    assert field.GetFilePathAttr().Get().path == "./volume.vdb"
    assert Path(field.GetFilePathAttr().Get().resolvedPath) == run.out / "volume.vdb"
    assert vol.GetPrim().GetAttribute("usdibl:volume:voxelSize").Get() == pytest.approx(run.grid.voxel_size)


def test_lights_layer_holds_the_extraction(run):
    stage = Usd.Stage.Open(str(run.out / "lights.usda"))
    lights = run.extraction.lights
    assert len(lights) == 2
    for i, light in enumerate(lights, start=1):
        prim = stage.GetPrimAtPath(f"/World/Lighting/Extracted/Light_{i}")
        assert prim.IsA(UsdLux.RectLight) and prim.HasAPI("UsdIblExtractedLightAPI")
        rect = UsdLux.RectLight(prim)
        assert rect.GetWidthAttr().Get() == pytest.approx(light.width, rel=1e-6)
        assert rect.GetHeightAttr().Get() == pytest.approx(light.height, rel=1e-6)
        api = UsdLux.LightAPI(prim)
        # default encoding: unit-mean texture, the mean radiance in intensity x color
        assert api.GetExposureAttr().Get() == 0.0 and api.GetNormalizeAttr().Get() is False
        scale = api.GetIntensityAttr().Get() * np.array(api.GetColorAttr().Get(), dtype=np.float64)
        np.testing.assert_allclose(scale, light.texture.reshape(-1, 3).mean(axis=0), rtol=1e-6)
        assert max(api.GetColorAttr().Get()) == 1.0
        tex = rect.GetTextureFileAttr().Get()
        assert tex.path == f"./lights/Light_{i}.exr"
        stored = read_image(tex.resolvedPath)
        np.testing.assert_allclose(stored.reshape(-1, 3).mean(axis=0), 1.0, rtol=1e-5)
        np.testing.assert_allclose(stored * scale, light.texture, rtol=1e-5, atol=1e-6 * light.texture.max())
        world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0)).T   # row -> column vectors
        np.testing.assert_allclose(world, light.world_from_light, atol=1e-12)
        # local -Z is the emission direction, towards the probes below the ceiling
        assert (world[:3, :3] @ [0, 0, -1]) @ [0, -1, 0] > 0.99
        values = {a: prim.GetAttribute(f"usdibl:light:{a}").Get() for a in
                  ("seed", "threshold", "eigenvalues", "sampleCount", "energyShare", "fitResidual")}
        np.testing.assert_allclose(values["seed"], light.seed, rtol=1e-6)
        np.testing.assert_allclose(values["eigenvalues"], light.eigenvalues, rtol=1e-6)
        assert values["threshold"] == pytest.approx(light.threshold, rel=1e-6) and values["threshold"] > 0
        assert values["sampleCount"] == light.sample_count > 1000
        assert values["energyShare"] == pytest.approx(light.energy_share, rel=1e-6)
        assert 0 < values["fitResidual"] < 0.05
        # no flag but the coverage extent's (light_extraction.extent, on since the eighth session)
        # and its turn onto the level plane where the views agree better there (twelfth session)
        flags = json.loads(prim.GetCustomDataByKey("usdibl:light"))["flags"]
        assert set(flags) <= {"extent-coverage", "levelled-by-coverage"} and flags == list(light.flags)
        if "levelled-by-coverage" in flags:     # the ceiling lamp is level: turned, it emits straight down
            assert (world[:3, :3] @ [0, 0, -1]) @ [0, -1, 0] == pytest.approx(1.0, abs=1e-12)
    assert lights[0].energy_share > lights[1].energy_share


def test_a_renderer_reproduces_the_measured_radiance(run, capture_dir):
    """Rays of the capture that saw a light, traced into lights.usda by the reference renderer."""
    from usdibl.spatial.radiance_samples import radiance_samples
    from usdibl_hydra import radiance_along
    from usdibl_hydra.scene import clear_scene_cache

    s = radiance_samples(load_capture(capture_dir), stride=2)
    y = s.radiance.astype(np.float64) @ LUM
    full = np.flatnonzero((np.abs(y - 1449.8) < 1.0) | (np.abs(y - 498.636) < 0.5))[::5]  # fully on a light
    clear_scene_cache()
    rendered = radiance_along(run.out / "lights.usda", s.origins[full], s.dirs[full].astype(np.float64), spp=1,
                              max_depth=1, threads=2)
    rel = np.abs(rendered @ LUM / y[full] - 1.0)
    assert full.size > 500
    assert np.mean(rel < 0.01) > 0.97, np.mean(rel < 0.01)     # a few pixels at the very edges miss


def test_rerun_gives_the_same_bytes(run, capture_dir):
    before = _snapshot(run.out)
    again = run_focal(load_capture(capture_dir), run.out, FocalSettings(threads=2), command="usdibl focal test")
    after = _snapshot(again.out)
    assert after.keys() == before.keys()
    for name in ("lights.usda", "volume.usda", "lights/Light_1.exr", "lights/Light_2.exr"):
        assert after[name] == before[name], name
    # OpenVDB stamps a random UUID into every file header (bytes 21-56): compare the rest, and the grids
    assert after["volume.vdb"][:21] == before["volume.vdb"][:21]
    assert after["volume.vdb"][57:] == before["volume.vdb"][57:]


def test_a_failure_leaves_out_untouched(run, capture_dir, monkeypatch, tmp_path):
    before = _snapshot(run.out)
    stamps = {p: p.stat().st_mtime_ns for p in run.out.rglob("*")}
    import usdibl.spatial.focal_stage as fs

    def boom(*a, **k):
        raise StageError("lights layer refused (test)")

    monkeypatch.setattr(fs, "write_lights_layer", boom)
    with pytest.raises(StageError, match="refused"):
        run_focal(load_capture(capture_dir), run.out, FocalSettings(threads=2, stride=4))
    monkeypatch.undo()
    assert _snapshot(run.out) == before
    assert {p: p.stat().st_mtime_ns for p in run.out.rglob("*")} == stamps
    assert not list(run.out.parent.glob(".OUT.partial-*"))
    # a missing frame fails before anything is written
    manifest = (capture_dir / "capture.json").read_text().replace("probe/probe.####.exr", "missing/p.####.exr")
    (tmp_path / "capture.json").write_text(manifest)
    with pytest.raises(FrameError, match="not found"):
        run_focal(load_capture(tmp_path / "capture.json"), run.out)
    assert _snapshot(run.out) == before


# ---------------------------------------------------------------------------------------------
# the lights-layer writer
def _spec(**kw) -> AreaLight:
    m = np.eye(4)
    m[:3, 3] = [0.5, 2.9, -0.4]
    base = dict(shape="rect", world_from_light=m, width=0.6, height=0.3, texture_file="./lights/Light_1.exr",
                seed=(0.5, 2.9, -0.4), threshold=75.0, eigenvalues=(0.2, 0.03, 0.01), sample_count=1234,
                energy_share=0.42, fit_residual=0.01, custom={"flags": ["border"]})
    base.update(kw)
    return AreaLight(**base)


def test_writer_authors_every_shape(tmp_path):
    write_exr(tmp_path / "lights" / "Light_1.exr", np.ones((2, 4, 3), np.float32))
    path = write_lights_layer(tmp_path / "lights.usda", [
        _spec(),
        _spec(shape="disk", radius=0.2, texture_file=None, radiance=(500.0, 250.0, 100.0)),
        _spec(shape="sphere", radius=0.05, texture_file=None, radiance=(90.0, 90.0, 90.0))], Provenance("test"))
    stage = Usd.Stage.Open(str(path))
    assert [i for i in validate_stage(stage) if i.severity == "Error"] == []
    rect = stage.GetPrimAtPath("/World/Lighting/Extracted/Light_1")
    disk = stage.GetPrimAtPath("/World/Lighting/Extracted/Light_2")
    sphere = stage.GetPrimAtPath("/World/Lighting/Extracted/Light_3")
    assert rect.IsA(UsdLux.RectLight) and disk.IsA(UsdLux.DiskLight) and sphere.IsA(UsdLux.SphereLight)
    for p in (rect, disk, sphere):
        assert p.HasAPI("UsdIblExtractedLightAPI")
        assert p.GetAttribute("usdibl:light:sampleCount").Get() == 1234
        assert p.GetAttribute("usdibl:light:energyShare").Get() == pytest.approx(0.42)
        assert UsdLux.LightAPI(p).GetNormalizeAttr().Get() is False
    # no texture input on Disk / Sphere lights: L = intensity x color
    api = UsdLux.LightAPI(disk)
    L = api.GetIntensityAttr().Get() * np.array(api.GetColorAttr().Get())
    np.testing.assert_allclose(L, [500.0, 250.0, 100.0], rtol=1e-6)
    assert UsdLux.DiskLight(disk).GetRadiusAttr().Get() == pytest.approx(0.2)
    assert UsdLux.SphereLight(sphere).GetTreatAsPointAttr().Get() is False
    assert '"border"' in rect.GetCustomDataByKey("usdibl:light")
    assert stage.GetPrimAtPath("/World/Lighting/Extracted").GetAttribute("colorSpace:name").Get() == "lin_rec709_scene"


def test_radiance_encoding_keeps_unit_radiometry(run, capture_dir, tmp_path):
    """--light-encoding radiance: the texture is the radiance, intensity 1, color 1 (method.md's first form)."""
    res = run_focal(load_capture(capture_dir), tmp_path / "OUT", FocalSettings(threads=2, light_encoding="radiance",
                                                                               voxel_size=run.grid.voxel_size))
    stage = Usd.Stage.Open(str(res.lights_layer))
    for i, light in enumerate(res.extraction.lights, start=1):
        prim = stage.GetPrimAtPath(f"/World/Lighting/Extracted/Light_{i}")
        api = UsdLux.LightAPI(prim)
        assert api.GetIntensityAttr().Get() == 1.0 and api.GetColorAttr().Get() == Gf.Vec3f(1, 1, 1)
        tex = UsdLux.RectLight(prim).GetTextureFileAttr().Get()
        np.testing.assert_array_equal(read_image(tex.resolvedPath), light.texture)
    with pytest.raises(SettingsError, match="light encoding"):
        FocalSettings(light_encoding="exposure")


def test_normalized_light_texture_round_trip_and_edges():
    from usdibl.usd.lights_layer import normalized_light_texture

    rng = np.random.default_rng(4)
    tex = rng.uniform(0, 3e4, (5, 7, 3)).astype(np.float32)
    tex[..., 2] = 0.0                                   # a channel that is dark everywhere
    norm, scale = normalized_light_texture(tex)
    assert norm.dtype == np.float32 and scale.dtype == np.float64
    np.testing.assert_allclose(norm[..., :2].reshape(-1, 2).mean(axis=0), 1.0, rtol=1e-6)
    assert np.all(norm[..., 2] == 0) and scale[2] == 0
    np.testing.assert_allclose(norm * scale, tex, rtol=1e-6, atol=1e-3)
    for bad in (np.full((2, 2, 3), np.nan, np.float32), -np.ones((2, 2, 3), np.float32), np.ones((4, 3))):
        with pytest.raises(StageError):
            normalized_light_texture(bad)


def test_writer_empty_layer_is_valid(tmp_path):
    path = write_lights_layer(tmp_path / "none.usda", [], Provenance("test"))
    stage = Usd.Stage.Open(str(path))
    assert stage.GetPrimAtPath("/World/Lighting/Extracted") and not stage.GetPrimAtPath(
        "/World/Lighting/Extracted").GetChildren()


def test_writer_refuses_bad_input(tmp_path):
    stage = new_stage(default_prim="World", provenance=Provenance("t"))
    with pytest.raises(StageError, match="shape"):
        define_extracted_light(stage, "/World/L", _spec(shape="cube"))
    with pytest.raises(StageError, match="rotation"):
        define_extracted_light(stage, "/World/L", _spec(world_from_light=np.diag([2.0, 1, 1, 1])))
    with pytest.raises(StageError, match="texture"):
        define_extracted_light(stage, "/World/L", _spec(texture_file=None))
    with pytest.raises(StageError, match="radiance"):
        define_extracted_light(stage, "/World/L", _spec(shape="disk", radius=0.1))
    with pytest.raises(StageError, match="width"):
        define_extracted_light(stage, "/World/L", _spec(width=0.0))
    with pytest.raises(StageError, match="parent"):
        define_extracted_light(stage, "/World/Nope/L", _spec())
    with pytest.raises(StageError, match="anchor"):
        define_extracted_light(stage, "/World/L", _spec(texture_file="/abs/t.exr"))
    assert not stage.GetPrimAtPath("/World/L")
    define_extracted_light(stage, "/World/L", _spec())
    with pytest.raises(StageError, match="already exists"):
        define_extracted_light(stage, "/World/L", _spec())
    # a layer that fails validation (its texture does not resolve) is not written at all
    with pytest.raises(StageError, match="UsdValidation"):
        write_lights_layer(tmp_path / "bad.usda", [_spec(texture_file="./missing.exr")], Provenance("t"))
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# the commands
def test_cli_focal(capture_dir, tmp_path, capsys):
    out = tmp_path / "cli"
    t = time.perf_counter()
    rc = main(["focal", str(capture_dir), "-o", str(out), "--stride", "2", "--threads", "2",
               "--min-energy-share", "0.05", "--seed=-1.2,2.95,-0.6", "--max-distance", "2.5"])
    wall = time.perf_counter() - t
    text = capsys.readouterr().out
    assert rc == 0 and text.startswith(f"wrote {out}") and "1 light(s)" in text, text
    print(f"\nusdibl focal --stride 2: {wall:.2f} s")
    stage = Usd.Stage.Open(str(out / "lights.usda"))
    light = stage.GetPrimAtPath("/World/Lighting/Extracted/Light_1")
    centre = np.array(UsdGeom.Xformable(light).ComputeLocalToWorldTransform(0).ExtractTranslation())
    assert np.linalg.norm(centre - [-1.2, 2.998, -0.6]) < 0.03     # pixels of 9.8 cm at 2 m (stride 2)
    assert not stage.GetPrimAtPath("/World/Lighting/Extracted/Light_2")


@pytest.mark.parametrize("argv, message", [
    (["--bounds", "1,2,3"], "--bounds"),
    (["--seed", "1,2"], "--seed"),
    (["--threshold", "lots"], "--threshold"),
    (["--bounds", "0,0,0,1,-1,1"], "max > min"),
])
def test_cli_focal_user_errors(capture_dir, tmp_path, capsys, argv, message):
    rc = main(["focal", str(capture_dir), "-o", str(tmp_path / "x")] + argv)
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_cli_focal_surface_slice(run, tmp_path, capsys):
    out = tmp_path / "slice.exr"
    rc = main(["focal-surface", str(run.out / "volume.vdb"), "--plane", "0,2.998,0", "0,-1,0", "--size", "6",
               "--res", "512", "-o", str(out), "--threads", "2"])
    assert rc == 0 and "512x512" in capsys.readouterr().out
    img = read_image(out)
    assert img.shape == (512, 512, 3)
    assert img.max() == pytest.approx(1500.0, rel=1e-3)           # the key light, in focus on the ceiling
    vol = read_focal_volume_vdb(run.out / "volume.vdb")
    t = time.process_time()
    focal_surface_plane(vol, (0, 2.998, 0), (0, -1, 0), 6.0, 512, threads=2)
    # a guard against a per-voxel Python path (seconds), not a benchmark (usdibl bench focal:
    # 79 ms idle): this process's CPU time, which other jobs' load does not inflate
    assert time.process_time() - t < 2.0


def _textured_wall_volume():
    """Rays from 3 x 3 x 3 probes onto a checkered wall at z = -1.2 (10 cm squares, 1 and 3 nits)."""
    from usdibl.probe.latlong import latlong_directions

    axes = np.linspace(-0.5, 0.5, 3)
    probes = np.array([[x, 1.5 + y, z] for z in axes for y in axes for x in axes])
    d = latlong_directions(256, 128, np.float64).reshape(-1, 3)
    o = np.repeat(probes, len(d), axis=0)
    d = np.tile(d, (len(probes), 1))
    rgb = np.full((len(o), 3), 0.2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-1.2 - o[:, 2]) / d[:, 2]
    hit = (d[:, 2] < -1e-6) & (t > 0)
    p = o[hit] + t[hit, None] * d[hit]
    checker = (np.floor(p[:, 0] / 0.1) + np.floor(p[:, 1] / 0.1)) % 2
    rgb[hit] = np.where(checker[:, None] > 0, 3.0, 1.0)
    grid = GridSpec.from_bounds((-1.5, 0.3, -1.6), (1.5, 2.7, 0.8), 0.04)
    return build_focal_volume(o, d, rgb.astype(np.float32), grid, threads=2)


def test_sweep_depth_map_finds_the_wall(tmp_path, capsys):
    vol = _textured_wall_volume()
    depth, image, focus = focal_sweep(vol, (0.0, 1.5, -1.0), (0, 0, 1), 0.8, 64, 17, 0.025, threads=2)
    assert depth.shape == (64, 64) and image.shape == (64, 64, 3) and np.isfinite(depth).all()
    # the wall is 0.2 m behind the middle plane; photo-consistency puts most pixels within a voxel of it
    assert np.median(depth) == pytest.approx(-0.2, abs=0.02)
    assert np.mean(np.abs(depth + 0.2) < 0.04) > 0.6
    # and through the command, from a .vdb
    from usdibl.spatial.focal_volume import write_focal_volume_vdb

    vdb = write_focal_volume_vdb(vol, tmp_path / "wall.vdb")
    rc = main(["focal-surface", str(vdb), "--plane=0,1.5,-1,0,0,1", "--size", "0.8", "--res", "64",
               "-o", str(tmp_path / "aif.exr"), "--sweep", "17", "--sweep-step", "0.025",
               "--depth-map", str(tmp_path / "depth.exr"), "--threads", "2"])
    assert rc == 0 and "depth" in capsys.readouterr().out
    np.testing.assert_allclose(read_image(tmp_path / "depth.exr", channels=1)[..., 0], depth, atol=1e-6)
    rc = main(["focal-surface", str(vdb), "--plane", "0,1.5,-1", "0,0,1", "--size", "0.8", "--res", "64",
               "-o", str(tmp_path / "x.exr"), "--sweep", "3"])
    assert rc == 2 and "together" in capsys.readouterr().err


def test_sweep_refines_the_minimum_to_the_parabola_vertex():
    # focus (offset - 0.03)^2 + 1 sampled on 5 planes 0.1 m apart: the vertex is recovered exactly
    # between planes; a minimum on the first plane is not refined; a pixel without data is NaN
    from usdibl.spatial.focal_sweep import refine_minimum

    offsets = (np.arange(5) - 2) * 0.1
    var = np.full((5, 1, 3), np.inf, np.float32)
    var[:, 0, 0] = (offsets - 0.03) ** 2 + 1.0
    var[:, 0, 1] = (offsets + 0.25) ** 2 + 1.0
    best = np.argmin(var, axis=0)
    depth, have, v0 = refine_minimum(var, best, offsets, 0.1)
    assert best[0].tolist() == [2, 0, 0] and have[0].tolist() == [True, True, False]
    assert depth[0, 0] == pytest.approx(0.03, abs=1e-5)
    assert depth[0, 1] == pytest.approx(-0.2, abs=1e-7)    # neighbours missing: the plane itself
    assert np.isnan(depth[0, 2])
    assert v0[0, 0] == pytest.approx(1.0009, abs=1e-6)


@pytest.mark.parametrize("given, method", [(None, "auto"), ("100", "percentile"), ("30", "percentile"),
                                           ("500nits", "auto")])
def test_cli_focal_threshold_selects_the_rule(capture_dir, tmp_path, monkeypatch, given, method):
    """--threshold F is the percentile rule even at the default factor; no --threshold is the
    scene's own choice; an absolute luminance is used as given."""
    from usdibl.spatial import focal_stage

    seen = {}

    class Stop(Exception):
        pass

    def fake_run_focal(capture, out, settings, **kw):
        seen["lights"] = settings.lights
        raise Stop

    monkeypatch.setattr(focal_stage, "run_focal", fake_run_focal)
    argv = ["focal", str(capture_dir), "-o", str(tmp_path / "x")] + (["--threshold", given] if given else [])
    with pytest.raises(Stop):
        main(argv)
    assert seen["lights"].threshold_method == method
    if given == "500nits":
        assert seen["lights"].threshold == 500.0
