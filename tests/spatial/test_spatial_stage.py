"""The spatial stage end to end: layers and their hygiene, materials, lights, openings, the far
field, a movable folder, --from-stage edits, atomic output, bad input and the CLI."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import usdibl  # noqa: F401


@pytest.fixture(scope="module")
def shared(spatial_shared):
    """The small spatial capture (3x3x3 256x128 panoramas, 12 frames) and one spatial run, shared
    (tests/spatial/conftest.py)."""
    cap, root, _ = spatial_shared
    return cap, root


def _truth():
    from usdibl_samples.room import default_room

    return default_room()


def _digest_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _asset_paths(layer):
    from pxr import Sdf

    out = []

    def visit(path):
        spec = layer.GetObjectAtPath(path)
        if isinstance(spec, Sdf.AttributeSpec) and spec.typeName in (Sdf.ValueTypeNames.Asset,):
            v = spec.default
            if v is not None and v.path:
                out.append(v.path)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return out


def test_layers_are_hygienic_valid_and_anchored(shared):
    from pxr import Sdf, Usd, UsdGeom

    from usdibl.usd.validate import require_valid

    _, root = shared
    out = root.parent
    for name in ("spatial.usda", "geometry.usdc", "lights.usda", "farfield.usda", "capture.usda", "volume.usda",
                 "pointcloud.usdc", "volume.vdb", "report.json"):
        assert (out / name).is_file(), name
    rl = Sdf.Layer.FindOrOpen(str(root))
    assert list(rl.subLayerPaths) == ["./geometry.usdc", "./lights.usda", "./farfield.usda", "./capture.usda",
                                      "./volume.usda"]
    assert rl.GetPrimAtPath("/World/PointCloud").payloadList.prependedItems[0].assetPath == "./pointcloud.usdc"
    for name in ("spatial.usda", "geometry.usdc", "lights.usda", "farfield.usda", "capture.usda", "volume.usda",
                 "pointcloud.usdc"):
        lay = Sdf.Layer.FindOrOpen(str(out / name))
        st = Usd.Stage.Open(lay)
        assert st.HasAuthoredMetadata("upAxis") and st.HasAuthoredMetadata("metersPerUnit"), name
        assert lay.defaultPrim, name
        assert "usdibl" in dict(lay.customLayerData), name
        for a in _asset_paths(lay):
            assert a.startswith("./") or a.startswith("../"), (name, a)
    stage = Usd.Stage.Open(str(root))
    require_valid(stage, str(root))
    # the point cloud, the probes and the focal volume are evidence, not for rendering
    for p in ("/World/PointCloud", "/World/Capture/Probes", "/World/FocalVolume"):
        assert UsdGeom.Imageable(stage.GetPrimAtPath(p)).ComputePurpose() == UsdGeom.Tokens.guide, p
    # the payload's prim type wins (the root only holds the arc): a drawable UsdGeomPoints
    cloud = stage.GetPrimAtPath("/World/PointCloud")
    assert cloud.GetTypeName() == "Points" and cloud.IsA(UsdGeom.Points)
    assert len(UsdGeom.Points(cloud).GetPointsAttr().Get()) > 1000
    assert len([p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]) == 12


def test_meshes_are_emissive_reprojected_surfaces(shared):
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    _, root = shared
    stage = Usd.Stage.Open(str(root))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert {p.GetName() for p in meshes} >= {"floor", "ceiling", "wall_xneg", "wall_xpos", "wall_zneg", "wall_zpos"}
    for prim in meshes:
        assert prim.HasAPI("UsdIblReprojectedSurfaceAPI")
        assert prim.GetAttribute("usdibl:surface:texelSize").Get() > 0
        assert prim.GetAttribute("usdibl:surface:sampleCount").Get() > 100
        conf = prim.GetAttribute("usdibl:surface:confidenceFile").Get()
        assert conf.resolvedPath and os.path.isfile(conf.resolvedPath)
        st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        assert st.GetInterpolation() == UsdGeom.Tokens.vertex and st.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        surf = mat.ComputeSurfaceSource()[0]
        assert surf.GetIdAttr().Get() == "UsdPreviewSurface"
        assert tuple(surf.GetInput("diffuseColor").Get()) == (0.0, 0.0, 0.0)
        # reflects nothing in either workflow: specularColor 0 (specular), ior 1 (metallic: F0 = 0)
        assert surf.GetInput("useSpecularWorkflow").Get() == 1
        assert tuple(surf.GetInput("specularColor").Get()) == (0.0, 0.0, 0.0)
        assert surf.GetInput("ior").Get() == 1.0 and surf.GetInput("metallic").Get() == 0.0
        tex = surf.GetInput("emissiveColor").GetConnectedSources()[0][0].source
        tex = UsdShade.Shader(tex.GetPrim())
        assert tex.GetInput("sourceColorSpace").Get() == "raw"
        assert tex.GetInput("wrapS").Get() == "clamp" and tex.GetInput("wrapT").Get() == "clamp"
        assert tex.GetInput("file").Get().resolvedPath
        reader = UsdShade.Shader(tex.GetInput("st").GetConnectedSources()[0][0].source.GetPrim())
        varname = reader.GetInput("varname")
        assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
        assert varname.GetTypeName() == Sdf.ValueTypeNames.String and varname.Get() == "st"


def test_lights_opening_and_far_field_match_the_room(shared):
    from pxr import Usd, UsdLux

    from usdibl.capture.frames import read_image

    _, root = shared
    rep = json.loads((root.parent / "report.json").read_text())
    stage = Usd.Stage.Open(str(root))
    rects = [UsdLux.RectLight(p) for p in stage.Traverse() if p.IsA(UsdLux.RectLight)]
    truth = _truth()
    assert len(rects) == 2
    from usdibl.usd.read import read_lights

    got = sorted(read_lights(root), key=lambda r: r["width"] * r["height"])
    for r in got:
        c = r["world_from_light"][:3, 3]
        t = min(truth.lights, key=lambda L: np.linalg.norm(L.centre - c))
        assert np.linalg.norm(t.centre[[0, 2]] - c[[0, 2]]) < 0.03
        assert sorted([r["width"], r["height"]]) == pytest.approx(sorted([t.width, t.height]), abs=0.04)
        assert -r["world_from_light"][1, 2] == pytest.approx(-1.0, abs=1e-6)  # emits straight down
    # the light sits in front of the ceiling, and most samples that look at it reach it
    for ls in rep["lights"]:
        assert ls["samples"] > 1000
        assert np.allclose(ls["measured_radiance"], ls["authored_radiance"], rtol=0.05)
    (op,) = rep["openings"]
    win = truth.windows[0].rect.corners
    assert op["mesh"] == "wall_xpos"
    c = np.asarray(op["corners"])
    assert np.abs(c.min(axis=0) - win.min(axis=0))[1:].max() < 0.12
    assert np.abs(c.max(axis=0) - win.max(axis=0))[1:].max() < 0.12
    dome = UsdLux.DomeLight_1(stage.GetPrimAtPath("/World/Lighting/FarField"))
    assert dome.GetTextureFormatAttr().Get() == "latlong" and dome.GetPoleAxisAttr().Get() == "Y"
    assert len(dome.GetPortalsRel().GetTargets()) == 1
    img = read_image(dome.GetTextureFileAttr().Get().resolvedPath)
    from usdibl.probe.latlong import latlong_directions

    d = latlong_directions(img.shape[1], img.shape[0], np.float64)
    assert np.all(img[d[..., 0] < -1e-3] == 0)  # cannot leave through the +X window: masked
    # through the window the dome is the courtyard (truth far field), roughly
    ff = truth.far_field.image
    from usdibl_samples.room import sample_latlong

    conf = read_image(str(root.parent / "textures" / "farfield.confidence.exr"))
    seen = conf[..., 2] > 0
    ref = sample_latlong(ff, d[seen])
    ratio = (img[seen] @ [0.2126, 0.7152, 0.0722]).mean() / (ref @ [0.2126, 0.7152, 0.0722]).mean()
    assert 0.8 < ratio < 1.25


def test_the_output_folder_can_be_moved(shared, tmp_path):
    from pxr import Usd, UsdUtils

    from usdibl_hydra import irradiance_at

    _, root = shared
    moved = tmp_path / "moved"
    shutil.copytree(root.parent, moved)
    stage = Usd.Stage.Open(str(moved / "spatial.usda"))
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(str(moved / "spatial.usda"))
    assert not unresolved
    for a in assets:
        assert str(moved) in str(a)
    p, n = np.array([[0.0, 1.5, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    assert np.allclose(irradiance_at(moved / "spatial.usda", p, n, spp=64, seed=3),
                       irradiance_at(root, p, n, spp=64, seed=3))
    del stage


def test_from_stage_reruns_on_edited_lights_and_geometry(shared, tmp_path):
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    cap, root = shared
    before = _digest_tree(Path(cap))
    edited = tmp_path / "edit" / "edited.usda"
    edited.parent.mkdir()
    stage = Usd.Stage.CreateNew(str(edited))
    stage.GetRootLayer().subLayerPaths = [os.path.relpath(root, edited.parent)]
    UsdGeom.SetStageUpAxis(stage, "Y")
    strip = [p for p in stage.Traverse() if p.IsA(UsdLux.RectLight) and p.GetAttribute("inputs:width").Get() > 1.0][0]
    UsdGeom.Imageable(strip).MakeInvisible()  # "deleted" by the user
    added = UsdLux.RectLight.Define(stage, "/World/Lighting/UserStrip")  # re-added by hand, radiance unknown
    added.CreateWidthAttr(1.2)
    added.CreateHeightAttr(0.3)
    m = Gf.Matrix4d(1.0)
    m.SetRow(0, Gf.Vec4d(1, 0, 0, 0))
    m.SetRow(1, Gf.Vec4d(0, 0, -1, 0))
    m.SetRow(2, Gf.Vec4d(0, 1, 0, 0))
    m.SetRow(3, Gf.Vec4d(1.02, 2.996, 0.9, 1))
    UsdGeom.Xformable(added).AddTransformOp().Set(m)
    box = UsdGeom.Cube.Define(stage, "/World/Geometry/not_a_mesh")  # a Cube is not a mesh: ignored
    box.CreateSizeAttr(0.1)
    table = UsdGeom.Mesh.Define(stage, "/World/Geometry/user_table_top")  # a mesh modelled by the user
    table.CreatePointsAttr([(-2.6, 0.75, -1.3), (-1.2, 0.75, -1.3), (-1.2, 0.75, -2.2), (-2.6, 0.75, -2.2)])
    table.CreateFaceVertexCountsAttr([4])
    table.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    out = tmp_path / "rerun"
    res = run_spatial(load_capture(cap), out, SpatialSettings(texel_size=0.06), from_stage=edited)
    assert "from_stage" in res.report["decisions"]
    # copied, not recomputed: a recomputed VDB carries new grid UUIDs, a recomputed point cloud
    # other bytes (was a wall-time bound, which other jobs' load broke)
    assert (out / "volume.vdb").read_bytes() == (root.parent / "volume.vdb").read_bytes()
    assert (out / "pointcloud.usdc").read_bytes() == (root.parent / "pointcloud.usdc").read_bytes()
    lights = {r["name"]: r for r in res.report["lights"]}
    assert len(lights) == 2 and "UserStrip" in lights
    assert lights["UserStrip"]["samples"] > 500
    assert np.allclose(lights["UserStrip"]["measured_radiance"], [480, 500, 540], rtol=0.08)
    # the user's top lies 3 cm under the stage's own table box (grown through free space towards
    # the true table with furniture.GROW_DEPTH, x -2.25 -> -2.55 m), which hides most of it: 76
    # samples on the seventh session's code (was > 100 with the shallower box)
    assert "user_table_top" in res.textures and res.textures["user_table_top"]["samples"] > 50
    from usdibl.usd.validate import require_valid

    require_valid(Usd.Stage.Open(str(out / "spatial.usda")), "rerun")
    # the openings survive the rerun: the edited stage's portals mask the far field again (a
    # rerun had lost them: no PortalLight, the dome masked to every direction)
    from usdibl.usd.read import read_portals

    first, again = read_portals(root), read_portals(out / "spatial.usda")
    assert len(first) >= 1 and len(again) == len(first)
    for a, b in zip(first, again):
        assert np.allclose(a["corners"], b["corners"], atol=1e-6) and np.allclose(a["normal_out"], b["normal_out"])
        assert a["area"] > 0.1
    assert _digest_tree(Path(cap)) == before  # inputs never modified


def test_a_failed_run_leaves_the_output_as_it_was(shared, tmp_path):
    from pxr import Usd, UsdGeom

    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.geometry import GeometryError
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    cap, root = shared
    out = tmp_path / "out"
    shutil.copytree(root.parent, out)
    before = _digest_tree(out)
    bad = tmp_path / "bad.usda"
    st = Usd.Stage.CreateNew(str(bad))
    m = UsdGeom.Mesh.Define(st, "/W/wall")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 0, 0)])
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    st.Save()
    with pytest.raises(GeometryError) as e:
        run_spatial(load_capture(cap), out, SpatialSettings(user_geometry=str(bad)))
    assert str(bad) in str(e.value) and "/W/wall" in str(e.value) and "zero area" in str(e.value)
    assert _digest_tree(out) == before
    assert not list(tmp_path.glob(".out.partial-*"))


def test_cli_spatial_help_errors_and_from_stage(shared, tmp_path, capsys):
    from usdibl.cli.spatial import main

    cap, root = shared
    with pytest.raises(SystemExit) as e:
        main(["spatial", "--help"])
    assert e.value.code == 0
    assert "--from-stage" in capsys.readouterr().out
    assert main(["spatial", str(tmp_path / "nope"), "-o", str(tmp_path / "o")]) == 2
    assert "error" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["spatial", str(cap), "-o", str(tmp_path / "o"), "--texel-size", "-1"])
    assert e.value.code == 2
    assert main(["spatial", str(cap), "-o", str(tmp_path / "o2"), "--from-stage", str(root),
                 "--texel-size", "0.1"]) == 0
    assert "wrote" in capsys.readouterr().out and (tmp_path / "o2" / "spatial.usda").is_file()


def test_no_frames_geometry_from_the_focal_volume_alone(spatial_no_frames):
    _, root = spatial_no_frames
    rep = json.loads((root.parent / "report.json").read_text())
    assert rep["point_cloud"]["sfm_points"] == 0 and rep["point_cloud"]["focal_points"] > 10000
    g = rep["geometry"]
    assert np.allclose(g["room_min"], [-3, 0, -2.5], atol=0.03) and np.allclose(g["room_max"], [3, 3, 2.5], atol=0.03)
    assert len(rep["openings"]) == 1 and len(rep["lights"]) == 2


def test_the_analysis_decision_is_recorded_in_the_root_layer(shared):
    # model only what the scene requires: the room's lighting varies across the 1.5 m capture
    # far beyond 5%, so the analysis says the spatial model is needed, with its measured error
    from pxr import Usd

    _, root = shared
    stage = Usd.Stage.Open(str(root))
    decisions = stage.GetRootLayer().customLayerData["usdibl"]["decisions"]
    analysis = decisions["analysis"]
    assert analysis["spatial_model_needed"] is True and analysis["errors"]["spatial"] > 0.1
    # frame-to-frame change here is change of position (the probe steps through the grid): the
    # dome decision of a grid capture says that holding one panorama would not do either
    assert analysis["dome"] == "time-sampled" and analysis["errors"]["spatial"] == max(
        analysis["errors"]["spatial"], 0.1)


# ---------------------------------------------------------------------------------------------
# the phases, one at a time, and the settings refused before any allocation


def test_settings_refuse_a_far_field_beyond_memory_with_its_estimate():
    from usdibl.errors import SettingsError
    from usdibl.spatial.spatial_stage import SpatialSettings

    with pytest.raises(SettingsError) as e:
        SpatialSettings(far_field_width=1_000_000)
    msg = str(e.value)
    assert msg.startswith("--far-field-width 1000000:") and "GiB" in msg and "\n" not in msg
    assert "needs about 8.2e+04 GiB" in msg          # 1e6 x 5e5 texels x 176 B = 8.8e13 B
    for bad in (7, 257, 0):
        with pytest.raises(SettingsError, match="--far-field-width"):
            SpatialSettings(far_field_width=bad)
    with pytest.raises(SettingsError, match="--tolerance"):
        SpatialSettings(analysis_tolerance=1.5)
    assert SpatialSettings(far_field_width=512).far_field_width == 512


def _square(scale: float):
    from usdibl.spatial.geometry import SurfaceMesh

    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64) * scale
    return SurfaceMesh("square", pts, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32), "user", {}, source="t.usda")


def test_atlas_budget_is_checked_before_xatlas():
    from usdibl.errors import GeometryError, SettingsError
    from usdibl.spatial.spatial_stage import check_atlas_budget

    check_atlas_budget([_square(1.0)], 0.01)                      # 1 m^2 at 1 cm: 1e4 texels
    with pytest.raises(SettingsError, match=r"--texel-size 1e-06: .* needs at least 1e\+12 texels"):
        check_atlas_budget([_square(1.0)], 1e-6, flag="--texel-size")
    with pytest.raises(GeometryError, match=r"coordinates reach 1e\+30 m"):
        check_atlas_budget([_square(1e30)], 0.25)
    with pytest.raises(GeometryError, match="atlas limit"):
        check_atlas_budget([_square(1e4)], 0.25)                 # 1e8 m^2: 1.6e9 texels > 8192^2


def test_from_stage_mesh_scaled_by_1e30_is_refused_before_any_work(shared, tmp_path):
    from pxr import Gf, Usd, UsdGeom

    from usdibl.errors import GeometryError
    from usdibl.spatial.spatial_stage import SpatialSettings, read_inputs

    _, root = shared
    edited = tmp_path / "huge.usda"
    stage = Usd.Stage.CreateNew(str(edited))
    stage.GetRootLayer().subLayerPaths = [os.path.relpath(root, tmp_path)]
    UsdGeom.Xformable(stage.OverridePrim("/World/Geometry")).AddScaleOp().Set(Gf.Vec3f(1e30, 1e30, 1e30))
    stage.GetRootLayer().Save()
    with pytest.raises(GeometryError, match=r"coordinates reach .*e\+30 m"):
        read_inputs(SpatialSettings(), edited)


def test_volume_phase_is_the_published_volume_from_the_samples_given(shared):
    """The focal volume is computed in memory from the samples phase's samples (built once)
    and equals the volume.vdb the run published (no write-then-read in between)."""
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.focal_volume import read_focal_volume_vdb
    from usdibl.spatial.spatial_stage import (EditedInputs, SpatialSettings, lights_phase, samples_phase,
                                              volume_phase)

    cap, root = shared
    capture = load_capture(cap)
    settings = SpatialSettings()
    sp = samples_phase(capture, settings)
    assert len(sp.samples) == 27 * 256 * 128
    vol = volume_phase(capture, sp.samples, settings, EditedInputs())
    assert vol.focal.samples is sp.samples
    stored = read_focal_volume_vdb(root.parent / "volume.vdb")
    assert vol.volume.grid == stored.grid and len(vol.volume) == len(stored)
    np.testing.assert_array_equal(vol.volume.ijk, stored.ijk)
    np.testing.assert_array_equal(vol.volume.count, stored.count)
    np.testing.assert_array_equal(vol.volume.mean, stored.mean)
    lp = lights_phase(vol, EditedInputs())
    assert [x.name for x in lp.lights] == ["Light_1", "Light_2"]
    assert all(x.stats["texture_scale"] is not None for x in lp.lights if x.shape == "rect")
