"""Bad input: clear errors for user mistakes, warnings + `skipped` for unrenderable content."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hydra_stages import add_camera, new_stage
from pxr import Sdf, UsdGeom, UsdLux, UsdShade

from usdibl_hydra import RenderError, render


def _basic(tmp_path, name="s.usda", camera=True):
    stage = new_stage(tmp_path / name)
    UsdLux.DomeLight.Define(stage, "/Dome")
    UsdGeom.Sphere.Define(stage, "/Ball")
    if camera:
        add_camera(stage, "/Cam", (0, 0, 5), (0, 0, 0))
    return stage


def test_missing_camera_names_path(tmp_path):
    _basic(tmp_path).Save()
    with pytest.raises(RenderError, match="/World/NoSuchCam"):
        render(tmp_path / "s.usda", camera="/World/NoSuchCam", spp=1, res=(4, 4))


def test_no_camera_in_stage_renders_the_default_view(tmp_path, caplog):
    _basic(tmp_path, camera=False).Save()
    with caplog.at_level(logging.WARNING, logger="usdibl_hydra"):
        result = render(tmp_path / "s.usda", spp=1, res=(4, 4))
    assert result.camera == "<default view>"
    assert any("no UsdGeomCamera" in r.getMessage() and "default view" in r.getMessage() for r in caplog.records)


def test_missing_stage_and_bad_args(tmp_path):
    with pytest.raises(RenderError, match="nope.usda"):
        render(tmp_path / "nope.usda", spp=1, res=(4, 4))
    _basic(tmp_path).Save()
    with pytest.raises(RenderError, match="spp"):
        render(tmp_path / "s.usda", spp=0, res=(4, 4))
    with pytest.raises(RenderError, match="resolution"):
        render(tmp_path / "s.usda", spp=1, res=(0, 4))


def test_missing_textures_warn_and_are_listed(tmp_path, caplog):
    stage = _basic(tmp_path)
    UsdLux.DomeLight(stage.GetPrimAtPath("/Dome")).GetTextureFileAttr().Set("missing_sky.exr")
    mat = UsdShade.Material.Define(stage, "/Mat")
    sh = UsdShade.Shader.Define(stage, "/Mat/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/Mat/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("textures/missing_albedo.png")
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((0.25, 0.5, 0.75, 1.0))
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/Ball")).Bind(mat)
    stage.Save()
    with caplog.at_level(logging.WARNING, logger="usdibl_hydra"):
        result = render(tmp_path / "s.usda", spp=1, res=(8, 8))
    text = caplog.text
    assert "missing_sky.exr" in text and "missing_albedo.png" in text
    assert any(s.startswith("/Dome:") and "missing_sky.exr" in s for s in result.skipped)
    assert any(s.startswith("/Mat/Tex:") and "missing_albedo.png" in s for s in result.skipped)
    # the dome falls back to its constant colour: background pixels are exactly 1
    assert np.all(result.image[0, 0] == 1.0)


def test_unsupported_prims_listed(tmp_path):
    stage = _basic(tmp_path)
    UsdGeom.Capsule.Define(stage, "/Pill")
    stage.DefinePrim("/Mystery", "SomeUnknownType")
    UsdLux.CylinderLight.Define(stage, "/Tube")
    UsdGeom.Cone.Define(stage, "/Hidden").MakeInvisible()  # invisible: silently skipped
    stage.Save()
    result = render(tmp_path / "s.usda", spp=1, res=(8, 8))
    sk = "\n".join(result.skipped)
    assert "/Pill: unsupported gprim type 'Capsule'" in sk
    assert "/Mystery: unknown prim type 'SomeUnknownType'" in sk
    assert "/Tube: unsupported light type 'CylinderLight'" in sk
    assert "/Hidden" not in sk
    assert np.all(np.isfinite(result.image))  # the rest still renders


def test_guide_purpose_not_rendered(tmp_path):
    stage = new_stage(tmp_path / "g.usda")
    add_camera(stage, "/Cam", (0, 0, 5), (0, 0, 0))
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    ball.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    UsdLux.DomeLight.Define(stage, "/Dome")
    stage.Save()
    img = render(tmp_path / "g.usda", spp=1, res=(8, 8)).image
    assert np.all(img == 1.0)  # only the dome is visible
