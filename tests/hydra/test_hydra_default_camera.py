"""``render`` of a stage without a camera: the default view (usdibl_hydra.scene.Scene.default_camera)."""
from __future__ import annotations

import math

import numpy as np
from hydra_stages import new_stage
from pxr import Gf, UsdGeom, UsdLux

from usdibl_hydra import render
from usdibl_hydra.scene import DEFAULT_CAMERA, DEFAULT_FRAMING_MARGIN, load_scene


def _ball(tmp_path, up="Y", centre=(2.0, 1.0, -3.0), radius=0.5):
    stage = new_stage(tmp_path / f"ball_{up}.usda", up=up)
    UsdLux.DomeLight.Define(stage, "/Dome").CreateIntensityAttr(1.0)
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    ball.CreateRadiusAttr(radius)
    ball.AddTranslateOp().Set(Gf.Vec3d(*centre))
    stage.GetRootLayer().Save()
    return str(tmp_path / f"ball_{up}.usda")


def test_default_view_frames_the_bounds_from_outside(tmp_path):
    centre, radius = np.array([2.0, 1.0, -3.0]), 0.5
    for up in ("Y", "Z"):
        scene = load_scene(_ball(tmp_path, up))
        cam = scene.camera(None)
        assert cam.path == DEFAULT_CAMERA
        eye = cam.world_from_camera[:3, 3]
        look = -cam.world_from_camera[:3, 2]
        to_centre = (centre - eye) / np.linalg.norm(centre - eye)
        assert np.dot(look, to_centre) > 1 - 1e-9  # looks at the centre of the bounds
        half = math.atan(0.5 * cam.v_aperture / cam.focal_length)
        # the bounding sphere (of the box around the ball: radius sqrt(3) r) fills 1/margin of the view
        seen = math.asin(math.sqrt(3) * radius / np.linalg.norm(centre - eye))
        assert abs(seen / half - math.asin(math.sin(half) / DEFAULT_FRAMING_MARGIN) / half) < 1e-6
        up_vec = cam.world_from_camera[:3, 1]
        assert up_vec[1 if up == "Y" else 2] > 0.5  # the image's up is the stage's up


def test_default_view_sees_the_ball_in_the_middle(tmp_path):
    img = render(_ball(tmp_path), spp=4, res=(16, 16), max_depth=1).image
    # grey ball under a white dome is darker than the dome behind it
    assert img[8, 8].mean() < 0.5 < img[0, 0].mean()


def test_dome_only_stage_is_seen_from_the_origin(tmp_path):
    stage = new_stage(tmp_path / "dome.usda")
    UsdLux.DomeLight.Define(stage, "/Dome").CreateIntensityAttr(3.0)
    stage.GetRootLayer().Save()
    result = render(str(tmp_path / "dome.usda"), spp=1, res=(4, 4))
    assert result.camera == DEFAULT_CAMERA
    assert np.allclose(result.image, 3.0)
    cam = load_scene(str(tmp_path / "dome.usda")).camera(None)
    assert np.allclose(cam.world_from_camera[:3, 3], 0.0)
