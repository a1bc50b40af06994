import json
from pathlib import Path

import numpy as np
import pytest

from usdibl.capture.manifest import frame_paths, load_capture
from usdibl.errors import CaptureError
from usdibl_samples.environment import yaw_matrix


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "capture.json"
    p.write_text(json.dumps(data))
    return p


def _base(**probe):
    p = {"projection": "mirrorball", "images": "probe/probe.####.exr", "frames": [1001, 1004],
         "mirrorball": {"center_px": [64, 64], "radius_px": 60, "distance_over_radius": None,
                        "reflectance": [0.6, 0.6, 0.6]}}
    p.update(probe)
    return {"usdibl_capture": 1, "name": "shot010", "up_axis": "Y", "meters_per_unit": 1.0,
            "color_space": "lin_rec709_scene", "fps": 25.0, "probe": p, "cameras": []}


def test_parses_and_resolves_paths(tmp_path):
    cap = load_capture(_write(tmp_path, _base()))
    assert cap.name == "shot010" and cap.fps == 25.0 and cap.probe.frames == (1001, 1002, 1003, 1004)
    assert cap.probe.images[0] == (tmp_path / "probe/probe.1001.exr").resolve()
    assert cap.probe.mirrorball.radius_px == 60 and cap.probe.mirrorball.distance_over_radius is None
    # a folder works as well as the file
    assert load_capture(tmp_path).probe.frames == cap.probe.frames


def test_frame_patterns():
    assert frame_paths("a.####.exr", [7, 1001]) == ["a.0007.exr", "a.1001.exr"]
    assert frame_paths("a.%04d.exr", [7]) == ["a.0007.exr"]
    assert frame_paths("a_%d.exr", [7]) == ["a_7.exr"]
    with pytest.raises(ValueError):
        frame_paths("a.exr", [1])


def test_list_of_images(tmp_path):
    cap = load_capture(_write(tmp_path, _base(images=["x.exr", "y.exr"], frames=[5, 6])))
    assert cap.probe.frames == (5, 6) and cap.probe.images[1].name == "y.exr"


def test_pose_interpolation_slerp_and_lerp(tmp_path):
    m0 = yaw_matrix(0.0)
    m1 = yaw_matrix(90.0)
    m1[:3, 3] = [2.0, 0.0, -4.0]
    cap = load_capture(_write(tmp_path, _base(poses=[{"frame": 1001, "world_from_probe": m0.tolist()},
                                                     {"frame": 1003, "world_from_probe": m1.tolist()}])))
    w = cap.probe.world_from_probe()
    np.testing.assert_allclose(w[1][:3, :3], yaw_matrix(45.0)[:3, :3], atol=1e-12)   # slerp halfway
    np.testing.assert_allclose(w[1][:3, 3], [1.0, 0.0, -2.0])                        # lerp halfway
    np.testing.assert_allclose(w[3], m1, atol=1e-12)                                 # held after the last pose
    # no poses: identity
    assert np.allclose(load_capture(_write(tmp_path, _base())).probe.world_from_probe(), np.eye(4))


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d.pop("usdibl_capture"), "usdibl_capture"),
    (lambda d: d.update(usdibl_capture=2), "usdibl_capture"),
    (lambda d: d.update(fps=-1), "fps"),
    (lambda d: d.update(fps="25"), "fps"),
    (lambda d: d.update(up_axis="X"), "up_axis"),
    (lambda d: d["probe"].update(projection="cube"), "probe.projection"),
    (lambda d: d["probe"].update(frames=[10, 1]), "probe.frames"),
    (lambda d: d["probe"].update(frames=[1]), "probe.frames"),
    (lambda d: d["probe"].update(images="probe.exr"), "probe.images"),
    (lambda d: d["probe"]["mirrorball"].update(radius_px=0), "probe.mirrorball.radius_px"),
    (lambda d: d["probe"]["mirrorball"].update(distance_over_radius=0.5), "probe.mirrorball.distance_over_radius"),
    (lambda d: d["probe"]["mirrorball"].update(reflectance=[0, 1, 1]), "probe.mirrorball.reflectance"),
    (lambda d: d["probe"]["mirrorball"].update(center_px=[1]), "probe.mirrorball.center_px"),
    (lambda d: d["probe"].pop("mirrorball"), "probe.mirrorball"),
    (lambda d: d["probe"].update(poses=[{"frame": 1001, "world_from_probe": [[1, 0], [0, 1]]}]),
     "probe.poses[0].world_from_probe"),
    (lambda d: d["probe"].update(poses=[{"frame": 1001, "world_from_probe": (2 * np.eye(4)).tolist()}]),
     "probe.poses[0].world_from_probe"),
    (lambda d: d["probe"].update(poses=[{"frame": 2, "world_from_probe": np.eye(4).tolist()},
                                        {"frame": 1, "world_from_probe": np.eye(4).tolist()}]), "probe.poses"),
    (lambda d: d.update(cameras=[{"image": "c.exr", "width": 0, "height": 2, "fx": 1, "fy": 1, "cx": 0, "cy": 0,
                                  "world_from_camera": np.eye(4).tolist()}]), "cameras[0]"),
])
def test_bad_fields_name_file_and_field(tmp_path, mutate, field):
    d = _base()
    mutate(d)
    path = _write(tmp_path, d)
    with pytest.raises(CaptureError) as err:
        load_capture(path)
    msg = str(err.value)
    assert str(path) in msg and f"'{field}'" in msg, msg


def test_unreadable_manifests(tmp_path):
    with pytest.raises(CaptureError, match="manifest not found"):
        load_capture(tmp_path / "nope.json")
    p = tmp_path / "capture.json"
    p.write_text("{not json")
    with pytest.raises(CaptureError, match=r"not valid JSON \(line 1"):
        load_capture(p)
    p.write_text("[]")
    with pytest.raises(CaptureError, match="JSON object"):
        load_capture(p)


def test_untracked_probe_is_level_in_a_z_up_world(tmp_path):
    from usdibl.capture.manifest import Z_UP_FROM_PROBE

    d = _base()
    d["probe"].pop("poses", None)
    d["up_axis"] = "Z"
    w = load_capture(_write(tmp_path, d)).probe.world_from_probe()
    assert np.allclose(w, Z_UP_FROM_PROBE)
    assert np.allclose(w[0, :3, :3] @ [0, 1, 0], [0, 0, 1]) and np.allclose(w[0, :3, :3] @ [0, 0, 1], [0, -1, 0])
    d["up_axis"] = "Y"
    assert np.allclose(load_capture(_write(tmp_path, d)).probe.world_from_probe(), np.eye(4))
    d["up_axis"] = "Z"
    d["probe"]["poses"] = [{"frame": 1001, "world_from_probe": np.eye(4).tolist()}]
    assert np.allclose(load_capture(_write(tmp_path, d)).probe.world_from_probe(), np.eye(4))  # tracked: as given
