"""A Z-up capture lights the same as the Y-up capture of the same scene (issue 14): the whole
temporal stage run on both, the written USD read back by usdibl_hydra."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

from usdibl.capture.manifest import load_capture
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl.usd.lux import POLE_Z_FROM_Y
from usdibl.usd.temporal_layer import DOME_PATH, SOURCES_PATH
from usdibl_samples.environment import write_environment_capture

C = POLE_Z_FROM_Y   # Y-up world -> Z-up world
W = 64


def _z_up_copy(cap_dir, out_dir):
    """The same shoot described in a Z-up world: up_axis Z, every pose C @ world_from_probe."""
    shutil.copytree(cap_dir, out_dir)
    m = json.loads((out_dir / "capture.json").read_text())
    m["up_axis"] = "Z"
    for p in m["probe"]["poses"]:
        w = np.asarray(p["world_from_probe"], dtype=np.float64)
        w[:3, :] = C @ w[:3, :]
        p["world_from_probe"] = w.tolist()
    (out_dir / "capture.json").write_text(json.dumps(m, indent=2))
    return out_dir / "capture.json"


@pytest.fixture(scope="module")
def runs(tmp_path_factory, hdri):
    d = tmp_path_factory.mktemp("upaxis")
    pano = np.array(hdri("sunset"))
    cap = write_environment_capture(pano, d / "cap_y", frames=range(1, 3), size=128, yaw_per_frame_deg=25.0,
                                    supersample=2)
    z_manifest = _z_up_copy(d / "cap_y", d / "cap_z")
    settings = TemporalSettings(width=W, supersample=1, filter_kind="none", sh_order=2)
    out = {}
    for name, manifest in (("Y", cap.manifest), ("Z", z_manifest)):
        out[name] = run_temporal(load_capture(manifest), d / f"out_{name}", settings, sources=1).layer
    return out


def _source_directions(layer):
    stage = Usd.Stage.Open(str(layer))
    dirs = []
    for prim in stage.GetPrimAtPath(SOURCES_PATH).GetChildren():
        m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(1.0))
        dirs.append(np.array(m.TransformDir(Gf.Vec3d(0, 0, 1))))   # towards the source (+Z; it shines along -Z)
    return np.array(dirs)


def test_z_up_capture_lights_like_the_y_up_one(runs):
    from usdibl_hydra import irradiance_at, radiance_along

    stage_z = Usd.Stage.Open(str(runs["Z"]))
    assert UsdGeom.GetStageUpAxis(stage_z) == "Z"
    assert UsdLux.DomeLight_1(stage_z.GetPrimAtPath(DOME_PATH)).GetPoleAxisAttr().Get() == "Z"
    rng = np.random.default_rng(7)
    dirs = rng.standard_normal((3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for t in (1.0, 2.0):
        rad_y = radiance_along(runs["Y"], np.zeros_like(dirs), dirs, time=t, spp=1, max_depth=1)
        rad_z = radiance_along(runs["Z"], np.zeros_like(dirs), dirs @ C.T, time=t, spp=1, max_depth=1)
        # the same texel along every ray but those a float quaternion moves across a texel edge
        assert np.mean(np.all(np.isclose(rad_y, rad_z, rtol=1e-5), axis=1)) > 0.99
    # the compact source: the same direction mapped through the axis change
    sy, sz = _source_directions(runs["Y"]), _source_directions(runs["Z"])
    assert len(sy) == 1 and len(sz) == 1
    np.testing.assert_allclose(sz, sy @ C.T, atol=1e-5)
    assert sz[0][2] > 0.0   # the sunset's sun is above the horizon: +Z of the Z-up stage
    normals = rng.standard_normal((26, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    e_y = irradiance_at(runs["Y"], np.zeros_like(normals), normals, time=1.0, spp=8192, seed=1, max_depth=1)
    e_z = irradiance_at(runs["Z"], np.zeros_like(normals), normals @ C.T, time=1.0, spp=8192, seed=1, max_depth=1)
    # Monte Carlo on each side (hemisphere sampling is not rotation-equivariant): seeds 1-5, worst
    # normal 1.0-2.0% apart, mean 0.25-0.34%
    np.testing.assert_allclose(e_z, e_y, rtol=0.04)


def test_untracked_z_up_capture_has_the_sky_up(tmp_path, hdri):
    """No poses: the probe is level in its capture's world (Rx(90) in a Z-up one), for probe-frame
    and world-aligned textures alike; without it the sky lay on the horizon."""
    from usdibl_hydra import radiance_along

    pano = np.array(hdri("sunset"))
    cap = write_environment_capture(pano, tmp_path / "cap_y", frames=range(1, 2), size=96, supersample=2,
                                    poses=False)
    shutil.copytree(tmp_path / "cap_y", tmp_path / "cap_z")
    m = json.loads((tmp_path / "cap_z" / "capture.json").read_text())
    m["up_axis"] = "Z"
    (tmp_path / "cap_z" / "capture.json").write_text(json.dumps(m))
    d = np.random.default_rng(9).standard_normal((2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    layers = {}
    for frame in ("probe", "world"):
        s = TemporalSettings(width=W, supersample=1, filter_kind="none", texture_frame=frame)
        for up, manifest in (("Y", cap.manifest), ("Z", tmp_path / "cap_z" / "capture.json")):
            layers[frame, up] = run_temporal(load_capture(manifest), tmp_path / f"{frame}_{up}", s).layer
        rad_y = radiance_along(layers[frame, "Y"], np.zeros_like(d), d, time=1.0, spp=1, max_depth=1)
        rad_z = radiance_along(layers[frame, "Z"], np.zeros_like(d), d @ C.T, time=1.0, spp=1, max_depth=1)
        rad_unmapped = radiance_along(layers[frame, "Z"], np.zeros_like(d), d, time=1.0, spp=1, max_depth=1)
        err = float(np.abs(rad_z - rad_y).sum() / np.abs(rad_y).sum())
        # probe frame: the same texture, texel-exact; world-aligned: the Z-up texture is resampled
        # through the 90 degree turn (64 px, the sunset's sun): measured 7.4% L1, 0 for the probe frame
        assert err < (1e-6 if frame == "probe" else 0.12), (frame, err)
        # the old behaviour repeated the Y-up numbers in the Z-up stage (sky along world +Y, on the
        # horizon): that reads 0 here; measured 110% L1
        assert float(np.abs(rad_unmapped - rad_y).sum() / np.abs(rad_y).sum()) > 0.5
    stage = Usd.Stage.Open(str(layers["probe", "Z"]))
    prim = stage.GetPrimAtPath(DOME_PATH)
    assert UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get() == "Z" and not UsdGeom.Xformable(prim).GetOrderedXformOps()


def test_value_clips_of_a_z_up_capture_light_like_its_single_layer(runs, tmp_path):
    """--chunk-frames: the clip layers carry the orient samples, the root the pole (Y there)."""
    from usdibl_hydra import radiance_along

    manifest = runs["Z"].parent.parent / "cap_z" / "capture.json"
    settings = TemporalSettings(width=W, supersample=1, filter_kind="none", sh_order=2)
    clipped = run_temporal(load_capture(manifest), tmp_path / "clips", settings, chunk_frames=1).layer
    d = np.random.default_rng(11).standard_normal((2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for t in (1.0, 2.0):
        a = radiance_along(runs["Z"], np.zeros_like(d), d, time=t, spp=1, max_depth=1)
        b = radiance_along(clipped, np.zeros_like(d), d, time=t, spp=1, max_depth=1)
        assert np.mean(np.all(np.isclose(a, b, rtol=1e-5), axis=1)) > 0.99, t
