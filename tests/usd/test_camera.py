"""The plate camera and the probe path in USD (usdibl.usd.camera): known 3D points projected
through the camera read back from USD (Gf.Camera frustum) land where the manifest's intrinsics
put them, at plate frames on fractional time codes; the probe path's samples are the poses."""
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom
from scipy.spatial.transform import Rotation

from usdibl.capture.manifest import load_capture
from usdibl.capture.plate import project_points
from usdibl.errors import StageError
from usdibl.temporal.outputs import time_code
from usdibl.usd.camera import (PLATE_CAMERA_PATH, PROBE_CURVE_PATH, PROBE_PATH, PlateCameraSpec, capture_prims,
                               define_capture_prims, define_plate_camera)
from usdibl.usd.stage import Provenance, new_stage


def _pose(euler_deg, t) -> list:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("yxz", euler_deg, degrees=True).as_matrix()
    m[:3, 3] = t
    return m.tolist()


def _capture(tmp_path: Path, *, mpu: float = 1.0, zoom: bool = False, **plate_kw):
    plate = {"images": "plate/plate.####.exr", "frames": [1001, 1006], "time_offset_frames": -1000.4,
             "resolution": [2048, 858], "focal_length_mm": 32.0, "sensor_mm": [24.89, 10.4275],
             "principal_point_offset_mm": [0.41, -0.27], "clipping_range": [0.1, 1000.0],
             "distortion": {"model": "brown_conrady", "k1": -0.03, "k2": 0.002, "k3": 0.0, "p1": 1e-4, "p2": 3e-5},
             "poses": [{"frame": 1001, "world_from_camera": _pose([5.0, -3.0, 1.0], [0.2, 1.6, 5.0])},
                       {"frame": 1003, "world_from_camera": _pose([25.0, 2.0, -2.0], [1.4, 1.7, 4.2])},
                       {"frame": 1006, "world_from_camera": _pose([60.0, 4.0, 0.5], [3.0, 1.5, 2.5])}]}
    if zoom:
        for pose, f in zip(plate["poses"], (24.0, 50.0, 85.0)):
            pose["focal_length_mm"] = f
    plate.update(plate_kw)
    poses = [{"frame": f, "world_from_probe": _pose([10.0 * f, 0.0, 0.0], [0.3 * f, 1.2, -0.1 * f])} for f in (1, 3, 6)]
    data = {"usdibl_capture": 1, "name": "shot", "fps": 25.0, "meters_per_unit": mpu,
            "probe": {"projection": "mirrorball", "images": "probe/p.####.exr", "frames": [1, 6], "poses": poses,
                      "mirrorball": {"center_px": [64, 64], "radius_px": 60, "radius_m": 0.04}},
            "plate": plate}
    (tmp_path / "capture.json").write_text(json.dumps(data))
    (tmp_path / "plate").mkdir(exist_ok=True)
    for f in range(1001, 1007):
        (tmp_path / "plate" / f"plate.{f}.exr").write_bytes(b"")
    return load_capture(tmp_path / "capture.json")


def _stage(capture, time_code_fn, layer: Path):
    stage = new_stage(default_prim="World", provenance=Provenance("test"), meters_per_unit=capture.meters_per_unit,
                      time_codes_per_second=24.0)
    define_capture_prims(stage, capture_prims(capture, capture.probe.frames, time_code_fn, layer))
    stage.GetRootLayer().Export(str(layer))
    return Usd.Stage.Open(str(layer))


def _usd_projection(stage, time: float, points: np.ndarray, resolution) -> np.ndarray:
    """Pixel coordinates of world points through the USD camera at ``time`` (Gf.Camera's frustum)."""
    gf = UsdGeom.Camera(stage.GetPrimAtPath(PLATE_CAMERA_PATH)).GetCamera(Usd.TimeCode(time))
    m = gf.frustum.ComputeViewMatrix() * gf.frustum.ComputeProjectionMatrix()
    w, h = resolution
    out = []
    for p in points:
        ndc = m.Transform(Gf.Vec3d(*p.tolist()))
        out.append([(ndc[0] + 1.0) * 0.5 * w, (1.0 - ndc[1]) * 0.5 * h])
    return np.asarray(out)


def _points(rng, plate, frame, n=64):
    """World points in front of the camera at a plate frame, spread over the whole image."""
    w2c = plate.world_from_camera([frame])[0]
    depth = rng.uniform(0.5, 40.0, n)
    x = rng.uniform(-0.45, 0.45, n) * plate.lens.sensor_mm[0] / plate.focal_length_mm([frame])[0] * depth
    y = rng.uniform(-0.45, 0.45, n) * plate.lens.sensor_mm[1] / plate.focal_length_mm([frame])[0] * depth
    cam = np.stack([x, y, -depth], axis=1)
    return cam @ w2c[:3, :3].T + w2c[:3, 3]


@pytest.mark.parametrize("mpu, zoom, start", [(1.0, False, None), (0.01, True, (1.0, 1001.0)), (1.0, True, None)])
def test_projection_through_usd_equals_the_manifest_intrinsics(tmp_path, mpu, zoom, start):
    cap = _capture(tmp_path, mpu=mpu, zoom=zoom)
    plate = cap.plate

    def tc(f: float) -> float:
        return time_code(f, cap.fps, 24.0, start)

    stage = _stage(cap, tc, tmp_path / "t.usda")
    rng = np.random.default_rng(7)
    worst = 0.0
    for frame, probe_frame in zip(plate.frames, plate.probe_frames(cap.fps)):
        t = tc(probe_frame)
        assert t != round(t)                         # the 0.4-frame offset: fractional time codes
        pts = _points(rng, plate, frame)
        want = project_points(plate, pts, frame)
        got = _usd_projection(stage, t, pts, plate.resolution)
        assert np.all((want > -1) & (want < np.asarray(plate.resolution) + 1))   # on the image
        worst = max(worst, float(np.abs(got - want).max()))
    assert worst < 1e-4, f"worst reprojection difference {worst:.2e} px"
    cam = UsdGeom.Camera(stage.GetPrimAtPath(PLATE_CAMERA_PATH))
    # lens units: tenths of a scene unit (25 mm is 0.25 on a metre stage, 25 on a centimetre one)
    assert cam.GetHorizontalApertureAttr().Get() == pytest.approx(24.89 / (100 * mpu), rel=1e-7)
    assert cam.GetPrim().GetAttribute("usdibl:lens:sensorMm").Get() == Gf.Vec2d(24.89, 10.4275)
    assert cam.GetFocalLengthAttr().GetNumTimeSamples() == (len(plate.frames) if zoom else 0)


def test_camera_between_frames_interpolates_pose_and_holds_the_plate(tmp_path):
    cap = _capture(tmp_path)

    def tc(f: float) -> float:
        return time_code(f, cap.fps, None)

    stage = _stage(cap, tc, tmp_path / "t.usda")
    prim = stage.GetPrimAtPath(PLATE_CAMERA_PATH)
    xf = UsdGeom.Xformable(prim)
    a, b = (tc(f) for f in cap.plate.probe_frames(cap.fps)[1:3])        # 1.6 and 2.6
    mid = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0.5 * (a + b))
    w = cap.plate.world_from_camera([1002.5])[0]                          # the manifest's slerp / lerp
    np.testing.assert_allclose(np.asarray(mid).T, w, atol=1e-9)
    assert [op.GetOpName() for op in xf.GetOrderedXformOps()] == ["xformOp:translate", "xformOp:orient"]
    plate = UsdGeom.BackPlateAPI(prim, "plate")
    image = plate.GetImageAttr()
    assert image.Get(a).path == "./plate/plate.1002.exr"
    assert image.Get(0.5 * (a + b)).path == "./plate/plate.1002.exr"   # an asset: held
    assert image.Get(b).path == "./plate/plate.1003.exr"
    assert prim.GetAttribute("usdibl:plate:pattern").Get() == "./plate/plate.####.exr"
    assert prim.GetAttribute("usdibl:plate:frame").Get(b) == 1003
    assert prim.GetAttribute("usdibl:lens:distortion:model").Get() == "brown_conrady"
    assert prim.GetAttribute("usdibl:lens:distortion:k1").Get() == -0.03
    assert "BackPlateAPI:plate" in prim.GetAppliedSchemas()


def test_probe_path_samples_are_the_poses(tmp_path):
    cap = _capture(tmp_path)

    def tc(f: float) -> float:
        return time_code(f, cap.fps, 24.0, (1.0, 1001.0))

    stage = _stage(cap, tc, tmp_path / "t.usda")
    probe = UsdGeom.Xformable(stage.GetPrimAtPath(PROBE_PATH))
    w = cap.probe.world_from_probe()
    for i, f in enumerate(cap.probe.frames):
        got = np.asarray(probe.ComputeLocalToWorldTransform(tc(f))).T
        np.testing.assert_allclose(got, w[i], atol=1e-9)
        assert probe.GetPrim().GetAttribute("usdibl:probe:frame").Get(tc(f)) == f
    translate = probe.GetOrderedXformOps()[0]
    assert translate.GetAttr().GetTimeSamples() == pytest.approx([1001 + (f - 1) * 24 / 25 for f in cap.probe.frames])
    curve = UsdGeom.BasisCurves(stage.GetPrimAtPath(PROBE_CURVE_PATH))
    np.testing.assert_allclose(np.asarray(curve.GetPointsAttr().Get()), w[:, :3, 3], atol=1e-6)
    assert curve.GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    assert UsdGeom.Sphere(stage.GetPrimAtPath(PROBE_PATH + "/Marker")).GetRadiusAttr().Get() == pytest.approx(0.04)


def test_bad_inputs_are_refused(tmp_path):
    stage = new_stage(default_prim="World", provenance=Provenance("test"))
    spec = PlateCameraSpec(times=[1.0, 2.0], plate_frames=[1, 2], world_from_camera=np.tile(np.eye(4), (2, 1, 1)),
                           focal_length_mm=np.array([35.0, 35.0]), sensor_mm=(36.0, 24.0))
    with pytest.raises(StageError, match="invalid prim path"):
        define_plate_camera(stage, "World/Cam", spec)
    with pytest.raises(StageError, match="strictly increasing"):
        define_plate_camera(stage, "/World/Cam", PlateCameraSpec(**{**spec.__dict__, "times": [2.0, 1.0]}))
    with pytest.raises(StageError, match="time codes for"):
        define_plate_camera(stage, "/World/Cam", PlateCameraSpec(**{**spec.__dict__, "times": [1.0]}))
    # a manifest with neither plate nor poses: nothing to write
    data = {"usdibl_capture": 1, "fps": 25.0, "probe": {"projection": "latlong", "images": "p.####.exr",
                                                        "frames": [1, 2]}}
    (tmp_path / "capture.json").write_text(json.dumps(data))
    assert capture_prims(load_capture(tmp_path / "capture.json"), [1, 2], float, tmp_path / "t.usda") is None


@pytest.mark.parametrize("chunk_frames", [None, 2])
def test_temporal_run_writes_the_plate_camera_and_probe_path_on_the_dome_time_codes(tmp_path, caplog, chunk_frames):
    """End to end: ``run_temporal`` with --fps-out 24 --start-frame 1001 puts each plate frame at
    the time code of the probe frame it was exposed at, in the same rule as the dome's samples;
    one time-sampled layer or value clips (``--chunk-frames 2``: the prims are in the root)."""
    from usdibl.temporal.pipeline import TemporalSettings
    from usdibl.temporal.run import run_temporal
    from usdibl.usd.temporal_layer import DOME_PATH
    from usdibl_samples.environment import write_environment_capture

    pano = np.ones((16, 32, 3), np.float32)
    env = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 4), size=32, supersample=1,
                                    yaw_per_frame_deg=30.0)
    data = json.loads(env.manifest.read_text())
    data["plate"] = {"images": "plate/plate.####.exr", "frames": [101, 103], "time_offset_frames": -99.5,
                     "resolution": [64, 36], "focal_length_mm": 35.0, "sensor_mm": [36.0, 20.25],
                     "poses": [{"frame": 101, "world_from_camera": _pose([0, 0, 0], [0, 1.5, 3.0])}]}
    env.manifest.write_text(json.dumps(data))
    (tmp_path / "cap" / "plate").mkdir()
    for f in (101, 102):       # 103 missing: no plate image at its time code, and a warning
        (tmp_path / "cap" / "plate" / f"plate.{f:04d}.exr").write_bytes(b"")
    with caplog.at_level(logging.WARNING):
        res = run_temporal(load_capture(env.manifest), tmp_path / "out", TemporalSettings(width=16, filter_kind="none"),
                           fps_out=24.0, start_frame=1001.0, chunk_frames=chunk_frames)
    assert "1 of 3 plate frames not found (plate.0103.exr)" in caplog.text
    stage = Usd.Stage.Open(str(res.layer))
    dome_times = stage.GetPrimAtPath(DOME_PATH).GetAttribute("inputs:texture:file").GetTimeSamples()
    frames_at = [1001.0, 1001.96, 1002.92]          # capture frames 1..3 at 24/25 from 1001
    assert all(min(abs(t - f) for t in dome_times) < 1e-9 for f in frames_at)   # (clips add boundary samples)
    cam = stage.GetPrimAtPath(PLATE_CAMERA_PATH)
    translate = UsdGeom.Xformable(cam).GetOrderedXformOps()[0].GetAttr()
    # plate 101 exposed at probe frame 1.5: 1001 + 0.5 * 24 / 25
    assert translate.GetTimeSamples() == pytest.approx([1001.48, 1002.44, 1003.40])
    image = UsdGeom.BackPlateAPI(cam, "plate").GetImageAttr().Get(1002.44)
    assert image.path == "../cap/plate/plate.0102.exr"
    assert UsdGeom.BackPlateAPI(cam, "plate").GetImageAttr().Get(1003.40).path == ""
    probe_times = UsdGeom.Xformable(stage.GetPrimAtPath(PROBE_PATH)).GetOrderedXformOps()[1].GetAttr().GetTimeSamples()
    assert probe_times == pytest.approx(frames_at)
