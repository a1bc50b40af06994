"""The capture layer's cameras project known points where the pinhole intrinsics do (Gf.Camera,
i.e. USD's own frustum, and usdibl_hydra's camera rays): off-centre principal points included."""
from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom

from usdibl.usd.spatial_layer import CameraSpec, write_capture_layer
from usdibl.usd.stage import Provenance


def test_camera_projects_known_points_like_its_intrinsics(tmp_path):
    w, h, fx, fy, cx, cy = 640, 480, 500.0, 520.0, 420.0, 200.0   # principal point off centre both ways
    pose = np.eye(4)
    pose[:3, 3] = (0.3, 1.2, 2.0)
    spec = CameraSpec("cam_0001", w, h, fx, fy, cx, cy, pose)
    path = write_capture_layer(tmp_path / "capture.usda", np.zeros((1, 3)), [1], [spec], Provenance(command="t"))
    stage = Usd.Stage.Open(str(path))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Capture/Cameras/cam_0001")).GetCamera(Usd.TimeCode.Default())
    frustum = cam.frustum
    view_proj = frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix()
    rng = np.random.default_rng(4)
    local = np.column_stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), rng.uniform(-6, -2, 20)])
    for p in local:   # camera looks down -Z
        expect = (cx + fx * p[0] / -p[2], cy - fy * p[1] / -p[2])
        ndc = view_proj.Transform(Gf.Vec3d(*(p + pose[:3, 3])))
        got = ((ndc[0] + 1) / 2 * w, (1 - ndc[1]) / 2 * h)
        np.testing.assert_allclose(got, expect, atol=1e-3)
