"""Geometry for spatial IBL: meshes, RANSAC planes and boxes, SfM at known poses, depth from
focus, user geometry and its errors."""
from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

import usdibl  # noqa: F401  (registers the schema plugin)
from usdibl.spatial.geometry import (SOURCE_FOCAL, GeometryError, PointCloud, fit_geometry, focal_point_cloud,
                                     ransac_planes, rectangle_mesh, sfm_point_cloud, tonemap_for_features,
                                     user_geometry, validate_mesh)


@pytest.fixture(scope="module")
def shared(spatial_shared):
    """The small spatial capture (3x3x3 256x128 panoramas, 12 frames) and one spatial run, shared
    (tests/spatial/conftest.py)."""
    cap, root, _ = spatial_shared
    return cap, root


def _room():
    from usdibl_samples.room import default_room

    return default_room()


def _dist_to_truth(points, room):
    best = np.full(len(points), np.inf)
    for s in room.surfaces:
        o, u, v = s.rect.origin, s.rect.u, s.rect.v
        a = np.clip((points - o) @ u / (u @ u), 0, 1)
        b = np.clip((points - o) @ v / (v @ v), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (o + a[:, None] * u + b[:, None] * v), axis=1))
    return best


def _cloud(p):
    p = np.asarray(p, dtype=np.float64)
    return PointCloud(p, np.zeros((len(p), 3), np.float32), np.full(len(p), SOURCE_FOCAL, np.int8),
                      np.zeros(len(p), np.float32))


def _box_points(lo, hi, n, rng, faces=("xneg", "xpos", "yneg", "ypos", "zneg", "zpos")):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    out = []
    for f in faces:
        axis = "xyz".index(f[0])
        p = rng.uniform(lo, hi, (n, 3))
        p[:, axis] = hi[axis] if f.endswith("pos") else lo[axis]
        out.append(p)
    return np.concatenate(out)


def test_rectangle_mesh_cuts_holes_and_winds_along_the_normal():
    pts, tri = rectangle_mesh([0, 0, 0], [4, 0, 0], [0, 3, 0], holes=[(0.25, 0.5, 0.2, 0.6)])
    q = pts[tri]
    n = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    assert np.all(n[:, 2] > 0) and np.allclose(n[:, :2], 0)
    area = 0.5 * np.linalg.norm(n, axis=1).sum()
    assert area == pytest.approx(12.0 - (1.0 * 1.2), rel=1e-12)
    # no triangle covers the hole's centre
    c = np.array([1.5, 1.2, 0.0])
    assert not any(np.all(np.cross(t[[1, 2, 0]] - t, c - t)[:, 2] >= 0) for t in q)


def test_ransac_finds_the_planes_of_a_noisy_room_with_outliers():
    rng = np.random.default_rng(1)
    p = _box_points([-3, 0, -2.5], [3, 3, 2.5], 1500, rng)
    p += rng.normal(0, 0.01, p.shape)
    p = np.concatenate([p, rng.uniform([-3, 0, -2.5], [3, 3, 2.5], (400, 3))])  # 4% outliers
    planes = ransac_planes(p, 0.03, min_inliers=200, seed=0)
    assert len(planes) >= 6
    found = sorted((tuple(np.round(np.abs(pl.normal), 2)), round(abs(pl.offset), 2)) for pl in planes[:6])
    expect = sorted([((1.0, 0.0, 0.0), 3.0)] * 2 + [((0.0, 1.0, 0.0), 0.0), ((0.0, 1.0, 0.0), 3.0)] +
                    [((0.0, 0.0, 1.0), 2.5)] * 2)
    for (n, off), (n0, off0) in zip(found, expect):
        assert np.allclose(n, n0, atol=0.02) and off == pytest.approx(off0, abs=0.015)


def test_fit_geometry_models_the_room_a_box_and_a_remainder_hull():
    rng = np.random.default_rng(2)
    room = _box_points([-3, 0, -2.5], [3, 3, 2.5], 3000, rng)
    table = _box_points([-2.6, 0.0, -2.2], [-1.2, 0.75, -1.3], 600, rng, faces=("ypos", "xpos", "zpos"))
    ball = rng.normal(size=(500, 3))
    ball = ball / np.linalg.norm(ball, axis=1, keepdims=True) * 0.3 + [1.0, 1.5, 1.0]
    pts = np.concatenate([room, table, ball]) + rng.normal(0, 0.005, (len(room) + len(table) + len(ball), 3))
    geo = fit_geometry(_cloud(pts), tolerance=0.04)
    assert np.allclose(geo.room_min, [-3, 0, -2.5], atol=0.015)
    assert np.allclose(geo.room_max, [3, 3, 2.5], atol=0.015)
    kinds = [m.kind for m in geo.meshes]
    assert kinds.count("room") == 6 and kinds.count("box") == 1 and kinds.count("remainder") == 1
    box = next(m for m in geo.meshes if m.kind == "box")
    # seen from the front only, the box reaches the wall behind it (-Z) and rests on the floor
    assert np.allclose(box.stats["lo_room"][:2], [-2.6, 0.0], atol=0.05)
    assert np.allclose(box.stats["hi_room"], [-1.2, 0.75, -1.3], atol=0.05)
    hull = next(m for m in geo.meshes if m.kind == "remainder")
    r = np.linalg.norm(hull.points - [1.0, 1.5, 1.0], axis=1)
    assert np.all(np.abs(r - 0.3) < 0.04)
    assert "Qhull" in hull.stats["library"]
    # room faces wound into the room
    floor = geo.mesh("floor")
    assert np.all(floor.face_normals()[:, 1] > 0.99)


def test_an_empty_point_cloud_is_a_clear_error():
    with pytest.raises(GeometryError, match=r"capture\.json: the point cloud is empty"):
        fit_geometry(PointCloud.empty(), source_name="shot/capture.json")


def test_validate_mesh_drops_zero_area_triangles_and_rejects_broken_meshes(caplog):
    pts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]]
    with caplog.at_level(logging.WARNING):
        p, tri, dropped = validate_mesh("m", pts, [4, 3], [0, 1, 2, 3, 0, 1, 4], where="a.usda (/W/m)")
    assert dropped == 1 and len(tri) == 2 and "zero-area" in caplog.text
    with pytest.raises(GeometryError, match=r"a\.usda \(/W/m\): mesh 'm': faceVertexIndices out of range"):
        validate_mesh("m", pts, [3], [0, 1, 7], where="a.usda (/W/m)")
    with pytest.raises(GeometryError, match="non-finite points"):
        validate_mesh("m", [[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [3], [0, 1, 2], where="a.usda")
    with pytest.raises(GeometryError, match="degenerate atlas"):
        validate_mesh("m", [[0, 0, 0], [1, 0, 0], [2, 0, 0]], [3], [0, 1, 2], where="a.usda")
    with pytest.raises(GeometryError, match="add up to"):
        validate_mesh("m", pts, [3, 3], [0, 1, 2], where="a.usda")


def test_user_geometry_from_a_broken_usd_layer_names_the_file_and_prim(tmp_path):
    from pxr import Usd, UsdGeom

    from usdibl.usd.geometry_layer import read_meshes

    path = tmp_path / "user.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/W")
    ok = UsdGeom.Mesh.Define(stage, "/W/good")
    ok.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0)])
    ok.CreateFaceVertexCountsAttr([3])
    ok.CreateFaceVertexIndicesAttr([0, 1, 2])
    UsdGeom.Xformable(ok).AddTranslateOp().Set((0.0, 2.0, 0.0))
    bad = UsdGeom.Mesh.Define(stage, "/W/broken")
    bad.CreatePointsAttr([(0, 0, 0), (1, 0, 0)])
    bad.CreateFaceVertexCountsAttr([3])
    bad.CreateFaceVertexIndicesAttr([0, 1, 5])
    stage.Save()
    with pytest.raises(GeometryError) as e:
        user_geometry(read_meshes(path), path)
    assert str(path) in str(e.value) and "/W/broken" in str(e.value) and "out of range" in str(e.value)
    recs = [r for r in read_meshes(path) if r["name"] == "good"]
    meshes = user_geometry(recs, path)
    assert meshes[0].kind == "user" and np.allclose(meshes[0].points[:, 1], [2.0, 2.0, 3.0])  # world transform
    with pytest.raises(GeometryError, match="no UsdGeomMesh"):
        user_geometry([], path)


def test_tonemap_for_features_is_8_bit_and_keeps_detail():
    rng = np.random.default_rng(0)
    img = np.exp(rng.normal(0, 0.1, (60, 80, 1))).astype(np.float32) * np.array([0.5, 0.4, 0.3], np.float32)
    img[:, 40:] *= 1000.0  # 10 stops brighter on the right
    g = tonemap_for_features(img)
    assert g.dtype == np.uint8 and g.shape == (60, 80)
    # local contrast normalisation: both halves keep their texture, the dark one far more than
    # through the display transform alone
    plain = tonemap_for_features(img, local_sigma_px=0)
    assert g[:, 5:35].std() > 5 and g[:, 45:75].std() > 5
    assert g[:, 5:35].std() > 3 * plain[:, 5:35].std()


def test_sfm_at_known_poses_triangulates_accurately_and_keeps_the_poses(shared, tmp_path):
    from usdibl.capture.manifest import load_capture

    cap = load_capture(shared[0])
    pc = sfm_point_cloud(cap, tmp_path / "sfm")
    st = pc.stats["sfm"]
    assert len(pc) > 300
    d = _dist_to_truth(pc.points, _room())
    assert np.median(d) < 0.01
    assert st["mean_reprojection_error_px"] < 1.0
    assert st["pose_check"]["ok"] and st["pose_check"]["median_epipolar_px"] < 0.5
    assert st["max_pose_change"] < 1e-9
    assert not (tmp_path / "sfm").exists()  # scratch removed
    # a rerun gives the same cloud, bit for bit, on two threads (feature extraction with two
    # COLMAP threads did not: 621 / 623 / 629 points in three runs of one family room)
    again = sfm_point_cloud(cap, tmp_path / "sfm2", threads=2)
    assert np.array_equal(again.points, pc.points) and np.array_equal(again.colors, pc.colors)


def test_sfm_warns_with_numbers_when_the_poses_disagree_with_the_images(shared, tmp_path, caplog):
    from usdibl.capture.manifest import load_capture
    from usdibl_samples.render import perturb_pose

    cap = load_capture(shared[0])
    rng = np.random.default_rng(5)
    cams = [dataclasses.replace(c, world_from_camera=tuple(map(tuple, perturb_pose(
        np.asarray(c.world_from_camera), 0.05, 3.0, rng)))) if i in (2, 5) else c for i, c in enumerate(cap.cameras)]
    with caplog.at_level(logging.WARNING):
        pc = sfm_point_cloud(dataclasses.replace(cap, cameras=tuple(cams)), tmp_path / "sfm")
    chk = pc.stats["sfm"]["pose_check"]
    assert not chk["ok"] and chk["median_epipolar_px"] > 1.0
    assert "disagree with the images" in caplog.text and "px" in caplog.text and "cameras[" in caplog.text


def test_depth_from_focus_finds_the_walls(shared):
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.focal_volume import read_focal_volume_vdb
    from usdibl.spatial.radiance_samples import radiance_samples

    cap = load_capture(shared[0])
    vol = read_focal_volume_vdb(shared[1].parent / "volume.vdb")
    s = radiance_samples(cap, stride=2)
    pc = focal_point_cloud(vol, s.origins, s.dirs, max_rays=6000, seed=1)
    assert len(pc) > 3000
    d = _dist_to_truth(pc.points, _room())
    assert np.median(d) < 0.03 and np.mean(d < 0.1) > 0.85


# ---------------------------------------------------------------------------------------------
# the steps of fit_geometry and sfm_point_cloud, each alone (small inputs, no capture)


def test_room_box_takes_the_extreme_strong_planes_and_names_unsupported_sides():
    from usdibl.spatial.geom.fit import room_box
    from usdibl.spatial.geom.planes import ransac_planes

    rng = np.random.default_rng(0)
    p = _box_points([-2, 0, -1.5], [2, 2.5, 1.5], 400, rng, faces=("xneg", "xpos", "yneg", "ypos", "zneg"))
    planes = ransac_planes(p, 0.02, min_inliers=50)
    lo, hi, stats = room_box(p, planes, np.eye(3), 12.0, 0.02, "cap.json")
    np.testing.assert_allclose(lo[:2], [-2, 0], atol=1e-9)
    np.testing.assert_allclose(hi[:2], [2, 2.5], atol=1e-9)
    assert lo[2] == pytest.approx(-1.5, abs=1e-9)
    # no wall at z = +1.5: the 99.5th percentile of the points, and the side is named
    assert 1.4 < hi[2] < 1.5 and stats["unsupported"] == ["zmax"]
    assert stats["planes"] == len(planes) == 5


def test_room_box_refuses_points_that_enclose_no_room():
    from usdibl.spatial.geom.fit import room_box
    from usdibl.spatial.geom.planes import ransac_planes

    rng = np.random.default_rng(1)
    p = np.c_[rng.uniform(-1, 1, 500), np.zeros(500), rng.uniform(-1, 1, 500)]   # a floor alone
    with pytest.raises(GeometryError, match=r"f\.json: the points do not enclose a room"):
        room_box(p, ransac_planes(p, 0.02, min_inliers=50), np.eye(3), 12.0, 0.02, "f.json")


def test_cluster_box_rests_furniture_on_the_floor_and_extends_one_seen_side():
    from usdibl.spatial.geom.fit import RoomFrame, cluster_box

    room = RoomFrame(np.eye(3), np.array([-2.0, 0.0, -1.5]), np.array([2.0, 2.5, 1.5]), 0.05)
    rng = np.random.default_rng(2)
    # a table top 0.15 m above the floor (within 4 tolerances: rests on it) seen from +z only
    qc = np.c_[rng.uniform(0.5, 1.0, 300), rng.uniform(0.15, 0.7, 300), np.full(300, 0.9)]
    blo, bhi, snapped = cluster_box(qc, room, centre=np.zeros(3))
    assert blo[1] == 0.0 and "ymin" in snapped
    # seen from one side, on the +z half of the room: extended towards the wall behind it (+z)
    assert "zextended" in snapped and blo[2] == pytest.approx(0.9) and bhi[2] == pytest.approx(1.5)
    assert 0.5 < blo[0] < 0.52 and 0.98 < bhi[0] < 1.0


def test_accept_shift_moves_only_to_sharp_minima_a_voxel_away():
    from usdibl.spatial.geom.fit import MOVE_CONTRAST, accept_shift

    assert accept_shift({"shift": 0.02, "contrast": MOVE_CONTRAST}, 0.02)
    assert not accept_shift({"shift": 0.019, "contrast": 10.0}, 0.02)          # under a voxel
    assert not accept_shift({"shift": 0.04, "contrast": MOVE_CONTRAST - 0.01}, 0.02)
    assert not accept_shift({"shift": 0.04, "contrast": float("nan")}, 0.02)


def test_fit_geometry_with_focal_points_raises_the_tolerance_to_the_voxel():
    from usdibl.spatial.geom.fit import FOCAL_TOLERANCE_VOXELS, _fit_tolerance

    class _Vol:
        grid = type("G", (), {"voxel_size": 0.1})()

        def __len__(self):
            return 1

    focal = _cloud(np.zeros((3, 3)))
    assert _fit_tolerance(focal, 0.02, _Vol()) == pytest.approx(FOCAL_TOLERANCE_VOXELS * 0.1)
    assert _fit_tolerance(focal, 0.02, None) == 0.02
    with pytest.raises(GeometryError, match="positive length"):
        _fit_tolerance(focal, -1.0, None)


def test_epipolar_distance_is_zero_for_true_correspondences_and_grows_off_the_line():
    from usdibl.spatial.geom.epipolar import cam_from_world, fundamental, sampson

    class Cam:
        def __init__(self, x):
            self.fx = self.fy = 100.0
            self.cx, self.cy = 64.0, 48.0
            self.world_from_camera = np.array([[1, 0, 0, x], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    c1, c2 = Cam(0.0), Cam(0.3)
    rng = np.random.default_rng(3)
    world = np.c_[rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), rng.uniform(-5, -2, 20)]   # USD cameras look down -Z

    def project(cam):
        m = cam_from_world(cam.world_from_camera)
        x = world @ m[:, :3].T + m[:, 3]
        assert np.all(x[:, 2] > 0)   # in front of the COLMAP camera
        return np.c_[cam.fx * x[:, 0] / x[:, 2] + cam.cx, cam.fy * x[:, 1] / x[:, 2] + cam.cy]

    x1, x2 = project(c1), project(c2)
    f = fundamental(c1, c2)
    assert np.max(sampson(f, x1, x2)) < 1e-9
    # a pure horizontal baseline: moving x2 vertically by 2 px puts it 2 px off its epipolar line
    np.testing.assert_allclose(sampson(f, x1, x2 + [0.0, 2.0]), 2.0 / np.sqrt(2.0), rtol=1e-6)


def test_tonemap_exposes_to_the_geometric_mean_luminance():
    rng = np.random.default_rng(4)
    img = (rng.random((16, 24, 3)) * 2.0).astype(np.float32)
    a = tonemap_for_features(img, local_sigma_px=0)
    # scaling the image (an exposure change) leaves the exposed image unchanged: the key is the
    # geometric mean luminance
    assert np.abs(a.astype(int) - tonemap_for_features(4.0 * img, local_sigma_px=0)).max() <= 1
    assert 40 < np.median(a) < 215 and a.std() > 10


# ---------------------------------------------------------------------------------------------
# the room's faces from evidence (issue 12: boxes metres off in 7 of 24 family rooms)


def _layer(axis, off, lo, hi, n, rng):
    """n points on the plane q[axis] = off, spread over [lo, hi] in the other axes."""
    p = rng.uniform(lo, hi, (n, 3))
    p[:, axis] = off
    return p


_PROBES = np.array([[x, y, z] for x in (-0.5, 0.0, 0.5) for y in (1.0, 1.5) for z in (-0.5, 0.0, 0.5)])


def test_room_box_rejects_a_weaker_layer_behind_the_ceiling_and_one_among_the_probes():
    from usdibl.spatial.geom.fit import room_box
    from usdibl.spatial.geom.planes import ransac_planes

    rng = np.random.default_rng(3)
    lo, hi = np.array([-3.0, 0.0, -2.0]), np.array([3.0, 3.0, 2.0])
    p = [_box_points(lo, hi, 800, rng)]
    # the layer of depth-from-focus minima 0.4 m behind a textureless ceiling (half its points;
    # seed 12 of the family: 544 and 453 points behind 956) and a panel among the probes (seed 20)
    p.append(_layer(1, 3.4, lo, hi, 400, rng))
    p.append(_layer(0, 0.25, [0, 0.2, -1.5], [0, 2.8, 1.5], 900, rng))
    p = np.concatenate(p)
    planes = ransac_planes(p, 0.03, min_inliers=50)
    blo, bhi, stats = room_box(p, planes, np.eye(3), 12.0, 0.03, "cap.json", views=_PROBES)
    np.testing.assert_allclose(blo, lo, atol=0.02)
    np.testing.assert_allclose(bhi, hi, atol=0.02)   # the ceiling at 3.0, not the layer at 3.4
    tried = stats["face_evidence"]["ymax"]["tried"]
    assert tried[0]["offset"] == pytest.approx(3.4, abs=0.02) and tried[0]["visible"] < 0.1
    assert stats["unsupported"] == [] and stats["unsure"] == []
    # without the probes (the points' median as the one viewpoint) the ceiling is still the one seen
    blo2, bhi2, _ = room_box(p, planes, np.eye(3), 12.0, 0.03, "cap.json")
    assert bhi2[1] == pytest.approx(3.0, abs=0.02)


def test_room_box_keeps_a_windowed_wall_and_the_wall_behind_weaker_layers_in_front():
    from usdibl.spatial.geom.fit import room_box
    from usdibl.spatial.geom.planes import ransac_planes

    rng = np.random.default_rng(4)
    lo, hi = np.array([-3.0, 0.0, -2.0]), np.array([3.0, 3.0, 2.0])
    faces = [f for f in ("xneg", "yneg", "ypos", "zpos") if f]
    p = [_box_points(lo, hi, 1200, rng, faces=faces)]
    p.append(_layer(2, -2.0, lo, hi, 200, rng))          # a wall of windows: a sixth of the far wall's
    p.append(_layer(0, 3.0, lo, hi, 500, rng))           # the wall at x = 3 ...
    p.append(_layer(0, 2.8, lo, hi, 250, rng))           # ... and weaker layers in front of it (seed 9)
    p.append(_layer(0, 2.65, lo, hi, 150, rng))
    p = np.concatenate(p)
    planes = ransac_planes(p, 0.03, min_inliers=50)
    blo, bhi, stats = room_box(p, planes, np.eye(3), 12.0, 0.03, "cap.json", views=_PROBES)
    assert blo[2] == pytest.approx(-2.0, abs=0.02)        # the old axis-wide share dropped it (200 < 0.25 x 1200)
    assert bhi[0] == pytest.approx(3.0, abs=0.02)
    assert stats["unsure"] == []


def test_room_box_leaves_out_a_cabinet_front_the_floor_runs_past_where_the_focal_volume_ends():
    from usdibl.spatial.geom.fit import room_box
    from usdibl.spatial.geom.planes import ransac_planes

    rng = np.random.default_rng(5)
    lo, hi = np.array([-3.0, 0.0, -2.0]), np.array([3.0, 3.0, 2.0])
    p = np.concatenate([_box_points(lo, hi, 600, rng, faces=("xneg", "yneg", "ypos", "zneg", "zpos")),
                        _layer(0, 1.6, [0, 0, -2], [0, 3, 2], 150, rng)])      # a cabinet front at x = 1.6
    edge = _layer(0, 2.2, [0, 0, -2], [0, 3, 2], 600, rng)                     # the grid ends at x = 2.2
    planes = ransac_planes(p, 0.03, min_inliers=50)
    blo, bhi, stats = room_box(p, planes, np.eye(3), 12.0, 0.03, "cap.json", views=_PROBES, edge_points=edge)
    # the floor and ceiling run 1.4 m past the cabinet front (room_faces.BEYOND_ALONE_SHARE): it is
    # not the wall, the room ends at its extreme points (the true wall at 3.0) ...
    assert bhi[0] == pytest.approx(3.0, abs=0.05)
    # ... said unsure, naming the plane left out
    assert any(u.startswith("xmax:") and "1.60 m are not the wall" in u for u in stats["unsure"]), stats["unsure"]
    assert stats["face_evidence"]["xmax"]["edge_points_beyond"] == 0      # the grid's end (2.2 m) is inside the side now


def test_volume_edge_points_are_the_ones_within_one_and_a_half_voxels_of_the_bounds():
    from types import SimpleNamespace

    from usdibl.spatial.geom.room_faces import EDGE_VOXELS, volume_edge_points

    vol = SimpleNamespace(grid=SimpleNamespace(bounds_min=(0.0, 0.0, 0.0), bounds_max=(2.0, 2.0, 2.0), voxel_size=0.1))
    p = np.array([[1.0, 1.0, 1.0], [0.14, 1.0, 1.0], [0.16, 1.0, 1.0], [1.0, 1.0, 1.86], [1.0, 1.84, 1.0]])
    assert EDGE_VOXELS == 1.5
    assert volume_edge_points(p, vol).tolist() == [False, True, False, True, False]


def test_family_room_3_at_64_px_every_face_right_or_said_unsure(tmp_path):
    """Seed 3 of the room family (4.5 x 3.5 x 4.7 m, a window onto an overcast sky, no frames) at
    64 px: the phases up to geometry, then each face of the fitted box against the true box. The
    ceiling the old fit put 0.16 m high at 128 px (a layer of minima behind it) is right; a face
    more than 10 cm off is flagged unsure (here zneg, 0.4 m out: no plane the probes see there, so
    the room ends at its extreme points, and says so)."""
    from usdibl.bench.geometry_family import fit_member, geometry_inputs

    sz = {"latlong_res": 64, "mirrorball_res": 64, "views": 0, "camera_size": (80, 60, 62.5)}
    rec = fit_member(geometry_inputs(3, tmp_path, sz))
    e = rec["face_error"]
    assert abs(e["ceiling"]) < 0.08 and abs(e["floor"]) < 0.03 and abs(e["xpos"]) < 0.03
    assert sum(abs(v) <= 0.1 for v in e.values()) >= 5
    assert all(abs(v) <= 0.1 or f in rec["unsure_faces"] for f, v in e.items()), (e, rec["unsure_faces"])
    assert "zneg" in rec["unsure_faces"] and e["zneg"] > 0.3
