"""The manifest's ``plate`` section (usdibl.capture.plate): parsing, timing, interpolation and the
pinhole projection against values computed by hand."""
import copy
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdibl.capture.manifest import load_capture
from usdibl.capture.plate import parse_plate, project_points
from usdibl.errors import CaptureError


def _pose(yaw_deg: float, t) -> list:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    m[:3, 3] = t
    return m.tolist()


PLATE = {
    "images": "plate/plate.####.exr", "frames": [1001, 1005], "time_offset_frames": -1000.5,
    "resolution": [1920, 1080], "focal_length_mm": 35.0, "sensor_mm": [36.0, 20.25],
    "principal_point_offset_mm": [0.3, -0.2], "clipping_range": [0.05, 500.0],
    "distortion": {"model": "brown_conrady", "k1": -0.05, "k2": 0.01, "k3": 0.0, "p1": 1e-4, "p2": -2e-4},
    "poses": [{"frame": 1001, "world_from_camera": _pose(0.0, [0.0, 1.5, 4.0])},
              {"frame": 1005, "world_from_camera": _pose(40.0, [2.0, 1.5, 4.0])}],
}


def _manifest(tmp_path: Path, plate) -> Path:
    data = {"usdibl_capture": 1, "name": "shot", "fps": 25.0,
            "probe": {"projection": "latlong", "images": "probe/p.####.exr", "frames": [1, 5]}, "plate": plate}
    p = tmp_path / "capture.json"
    p.write_text(json.dumps(data))
    return p


def test_plate_parses_with_frames_timing_and_interpolated_poses(tmp_path):
    cap = load_capture(_manifest(tmp_path, PLATE))
    plate = cap.plate
    assert plate.frames == (1001, 1002, 1003, 1004, 1005) and plate.resolution == (1920, 1080)
    assert plate.images[2] == tmp_path.resolve() / "plate/plate.1003.exr" and plate.pattern == PLATE["images"]
    assert plate.lens.sensor_mm == (36.0, 20.25) and dict(plate.lens.distortion)["p2"] == -2e-4
    assert plate.clipping_range == (0.05, 500.0)
    # plate frame p exposed at probe frame p + offset (one rate), fractional
    np.testing.assert_allclose(plate.probe_frames(cap.fps), [0.5, 1.5, 2.5, 3.5, 4.5])
    # the plate at 50 fps against a 25 fps probe: seconds kept, p * 25 / 50 + offset
    faster = parse_plate({**PLATE, "fps": 50.0}, cap.path)
    np.testing.assert_allclose(faster.probe_frames(25.0, [1002]), [1002 * 0.5 - 1000.5])
    w = plate.world_from_camera()
    halfway = Rotation.from_matrix(w[2, :3, :3]).as_euler("yxz", degrees=True)
    np.testing.assert_allclose(halfway, [20.0, 0.0, 0.0], atol=1e-9)      # slerp
    np.testing.assert_allclose(w[2, :3, 3], [1.0, 1.5, 4.0], atol=1e-12)   # lerp
    assert not plate.zoom and np.all(plate.focal_length_mm() == 35.0)
    # no plate: None, and a manifest without one is unchanged
    assert load_capture(_manifest(tmp_path, None)).plate is None


def test_zoom_per_pose_focal_length(tmp_path):
    plate = copy.deepcopy(PLATE)
    plate["poses"][0]["focal_length_mm"] = 24.0
    plate["poses"][1]["focal_length_mm"] = 72.0
    del plate["focal_length_mm"]
    p = load_capture(_manifest(tmp_path, plate)).plate
    assert p.zoom
    np.testing.assert_allclose(p.focal_length_mm(), [24.0, 36.0, 48.0, 60.0, 72.0])


def test_projection_matches_hand_computation():
    plate = parse_plate({**PLATE, "poses": [{"frame": 1001, "world_from_camera": _pose(0.0, [0.0, 1.5, 4.0])}]},
                        Path("/x/capture.json"))
    fx, fy = 35.0 * 1920 / 36.0, 35.0 * 1080 / 20.25
    cx, cy = 960.0 + 0.3 * 1920 / 36.0, 540.0 + 0.2 * 1080 / 20.25   # offset +y up: the centre moves up
    # on the optical axis, 3 m in front: the principal point
    np.testing.assert_allclose(project_points(plate, [[0.0, 1.5, 1.0]], 1001), [[cx, cy]], atol=1e-9)
    # 10 degrees right and 5 degrees up at 2 m depth
    depth = 2.0
    point = [depth * math.tan(math.radians(10)), 1.5 + depth * math.tan(math.radians(5)), 4.0 - depth]
    want = [cx + fx * math.tan(math.radians(10)), cy - fy * math.tan(math.radians(5))]
    np.testing.assert_allclose(project_points(plate, [point], 1003), [want], atol=1e-9)
    # behind the camera: NaN
    assert np.all(np.isnan(project_points(plate, [[0.0, 1.5, 6.0]], 1001)))
    # distortion (OpenCV's forward model) at x = 0.2, y = -0.1 (image y down)
    x, y = 0.2, -0.1
    r2 = x * x + y * y
    k = 1 - 0.05 * r2 + 0.01 * r2 ** 2
    xd = x * k + 2 * 1e-4 * x * y + (-2e-4) * (r2 + 2 * x * x)
    yd = y * k + 1e-4 * (r2 + 2 * y * y) + 2 * (-2e-4) * x * y
    got = project_points(plate, [[x * depth, 1.5 - y * depth, 4.0 - depth]], 1001, distort=True)
    np.testing.assert_allclose(got, [[cx + fx * xd, cy + fy * yd]], atol=1e-9)


@pytest.mark.parametrize("change, field", [
    ({"poses": []}, "plate.poses"),
    ({"poses": [{"frame": 1001, "world_from_camera": np.diag([2.0, 2, 2, 1]).tolist()}]},
     "plate.poses[0].world_from_camera"),
    ({"poses": [{"frame": 1002, "world_from_camera": _pose(0, [0, 0, 0])},
                {"frame": 1001, "world_from_camera": _pose(0, [0, 0, 0])}]}, "plate.poses"),
    ({"focal_length_mm": 0.035}, "plate.focal_length_mm"),        # metres, not mm
    ({"focal_length_mm": float("nan")}, "plate.focal_length_mm"),
    ({"focal_length_mm": None}, "plate.focal_length_mm"),           # none anywhere
    ({"sensor_mm": [36.0]}, "plate.sensor_mm"),
    ({"resolution": [1920.5, 1080]}, "plate.resolution"),
    ({"resolution": None}, "plate.resolution"),
    ({"frames": [1005, 1001]}, "plate.frames"),
    ({"frames": None}, "plate.frames"),
    ({"clipping_range": [10.0, 1.0]}, "plate.clipping_range"),
    ({"distortion": {"model": "fisheye"}}, "plate.distortion.model"),
    ({"distortion": {"k1": "big"}}, "plate.distortion.k1"),
    ({"time_offset_frames": 1e300}, "plate.time_offset_frames"),
    ({"fps": 0}, "plate.fps"),
    ({"images": "plate/plate.exr"}, "plate.images"),
    ({"images": ["a.exr"]}, "plate.images"),
])
def test_bad_plate_fields_name_the_manifest_and_field(tmp_path, change, field):
    path = _manifest(tmp_path, {**PLATE, **change})
    with pytest.raises(CaptureError) as err:
        load_capture(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)


def test_unknown_keys_and_anamorphic_pixels_are_warned(tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        load_capture(_manifest(tmp_path, {**PLATE, "focal_mm": 35, "sensor_mm": [36.0, 24.0]}))
    text = caplog.text
    assert "plate.focal_mm" in text and "non-square pixels" in text
    assert "unknown key 'plate'" not in text     # the manifest knows the section
