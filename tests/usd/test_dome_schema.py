"""--dome-schema and the Z-up stage: the written dome lights the same whatever its schema and up
axis, measured by usdibl_hydra reading the USD (radiance along rays, irradiance, SH)."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdLux
from scipy.spatial.transform import Rotation

from usdibl.io.images import write_latlong_texture
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.sh.project import project_latlong
from usdibl.usd.lux import POLE_Z_FROM_Y, dome_orientation
from usdibl.usd.stage import Provenance
from usdibl.usd.temporal_layer import DOME_PATH, TemporalLayer, write_temporal_layer

W = 64
C = POLE_Z_FROM_Y   # Y-up world -> Z-up world (+Y -> +Z, +Z -> -Y)
SUN = np.array([0.6, 0.5, 0.3]) / np.linalg.norm([0.6, 0.5, 0.3])


def _radiance(d: np.ndarray) -> np.ndarray:
    """A smooth, asymmetric sky in the texture frame: bright above (+Y), a warm lobe at SUN."""
    up = np.clip(d[..., 1], 0, None)[..., None]
    lobe = np.exp(-np.sum((d - SUN) ** 2, axis=-1) / 0.15)[..., None]
    return (0.2 + 2.0 * up * np.array([0.5, 0.7, 1.0]) + 3.0 * lobe * np.array([1.0, 0.8, 0.5])).astype(np.float32)


@pytest.fixture(scope="module")
def texture(tmp_path_factory):
    d = tmp_path_factory.mktemp("dome")
    img = _radiance(latlong_directions(W, W // 2, np.float64))
    write_latlong_texture(d / "textures" / "sky.exr", img)
    return d, img


def _layer(folder, name, img, rotations, up_axis, schema):
    path = folder / f"{name}.usda"
    sh = project_latlong(img, 2)
    layer = TemporalLayer(frames=[1, 2], fps=24.0, textures=["./textures/sky.exr"] * 2, sh=[sh, sh], sh_order=2,
                          rotations=rotations, up_axis=up_axis, dome_schema=schema)
    return write_temporal_layer(path, layer, Provenance(command="test"))


def _dirs(n, seed):
    v = np.random.default_rng(seed).standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _true_irradiance(img, world_from_texture, normals):
    """E(n) = sum L cos dw over the texels (the texture's own piecewise-constant radiance)."""
    d = latlong_directions(W, W // 2, np.float64).reshape(-1, 3) @ np.asarray(world_from_texture).T
    dw = np.broadcast_to(latlong_solid_angles(W, W // 2), (W // 2, W)).reshape(-1)
    cos = np.clip(normals @ d.T, 0, None)
    return cos @ (img.reshape(-1, 3).astype(np.float64) * dw[:, None])


def _hydra(path, dirs, normals, time=1.0):
    from usdibl_hydra import irradiance_at, radiance_along

    origins = np.zeros_like(dirs)
    rad = radiance_along(path, origins, dirs, time=time, spp=1, seed=3, max_depth=1)
    irr = irradiance_at(path, np.zeros_like(normals), normals, time=time, spp=8192, seed=5, max_depth=1)
    return rad, irr


def _world_sh(path, time=1.0):
    from usdibl_hydra.prt import dome_sh_world
    from usdibl_hydra.scene import load_scene

    return dome_sh_world(load_scene(str(path), time), 2)


def test_both_schemas_light_identically_on_a_y_up_stage(texture):
    folder, img = texture
    rot = Rotation.from_rotvec([0.3, -1.1, 0.4]).as_matrix()
    a = _layer(folder, "y_dome1", img, [rot, rot], "Y", "DomeLight_1")
    b = _layer(folder, "y_dome", img, [rot, rot], "Y", "DomeLight")
    sa, sb = Usd.Stage.Open(str(a)), Usd.Stage.Open(str(b))
    assert sa.GetPrimAtPath(DOME_PATH).GetTypeName() == "DomeLight_1"
    assert UsdLux.DomeLight_1(sa.GetPrimAtPath(DOME_PATH)).GetPoleAxisAttr().Get() == "Y"
    assert sb.GetPrimAtPath(DOME_PATH).GetTypeName() == "DomeLight"
    assert not sb.GetPrimAtPath(DOME_PATH).HasAttribute("poleAxis")
    dirs, normals = _dirs(2000, 0), _dirs(26, 1)
    rad_a, irr_a = _hydra(a, dirs, normals)
    rad_b, irr_b = _hydra(b, dirs, normals)
    # same texel for every ray but where the float quaternion moves a ray across a texel edge
    assert np.mean(np.all(np.isclose(rad_a, rad_b, rtol=1e-6), axis=1)) > 0.99
    np.testing.assert_allclose(irr_a, irr_b, rtol=2e-3)
    truth = _true_irradiance(img, rot, normals)
    # 8192 importance-sampled paths per normal, seeds 5..12: worst normal 0.95-2.2% off the texel
    # sum (mean 0.3-0.6%)
    np.testing.assert_allclose(irr_a, truth, rtol=0.035)
    np.testing.assert_allclose(_world_sh(a), _world_sh(b), atol=1e-5)


@pytest.mark.parametrize("schema", ["DomeLight_1", "DomeLight"])
def test_z_up_stage_puts_the_sky_up_and_lights_like_y_up(texture, schema):
    folder, img = texture
    yaw = Rotation.from_rotvec([0.0, 0.7, 0.0]).as_matrix()   # a yawed probe in the Y-up world
    y = _layer(folder, f"yup_{schema}", img, [yaw, yaw], "Y", schema)
    z = _layer(folder, f"zup_{schema}", img, [C @ yaw, C @ yaw], "Z", schema)   # the same probe, Z-up world
    stage = Usd.Stage.Open(str(z))
    prim = stage.GetPrimAtPath(DOME_PATH)
    if schema == "DomeLight_1":
        assert UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get() == "Z"
    dirs, normals = _dirs(2000, 2), _dirs(26, 3)
    rad_y, irr_y = _hydra(y, dirs, normals)
    rad_z, irr_z = _hydra(z, dirs @ C.T, normals @ C.T)
    assert np.mean(np.all(np.isclose(rad_y, rad_z, rtol=1e-6), axis=1)) > 0.99
    # hemisphere sampling is not rotation-equivariant, so each against the texel sum (3.5%, as above)
    truth = _true_irradiance(img, yaw, normals)
    np.testing.assert_allclose(irr_y, truth, rtol=0.035)
    np.testing.assert_allclose(irr_z, truth, rtol=0.035)
    # the sky is up: world +Z of the Z-up stage sees the texture's top (+Y) radiance
    up, _ = _hydra(z, np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(up[0], _radiance(np.array([0.0, 1.0, 0.0])), rtol=0.05)
    from usdibl_hydra.sh import sh_rotation

    np.testing.assert_allclose(_world_sh(z), sh_rotation(C, 2) @ _world_sh(y), atol=1e-4)


def test_level_probe_on_a_z_up_stage_needs_no_xform_with_dome_light_1(texture):
    folder, img = texture
    z = _layer(folder, "level_z", img, [C, C], "Z", "DomeLight_1")
    stage = Usd.Stage.Open(str(z))
    prim = stage.GetPrimAtPath(DOME_PATH)
    assert UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get() == "Z"
    assert not UsdGeom.Xformable(prim).GetOrderedXformOps()
    plain = _layer(folder, "level_z_plain", img, [C, C], "Z", "DomeLight")
    plain_stage = Usd.Stage.Open(str(plain))
    ops = UsdGeom.Xformable(plain_stage.GetPrimAtPath(DOME_PATH)).GetOrderedXformOps()
    assert len(ops) == 1 and ops[0].GetOpType() == UsdGeom.XformOp.TypeOrient


def test_dome_orientation_rules():
    r = Rotation.from_rotvec([0.2, 0.3, -0.1]).as_matrix()
    assert dome_orientation([r], "Y", "DomeLight_1")[0] == "Y"
    pole, (x,) = dome_orientation([r], "Z", "DomeLight_1")
    assert pole == "Z"
    np.testing.assert_allclose(x @ C, r, atol=1e-12)   # xform x pole = world_from_texture
    assert dome_orientation([np.eye(3)], "Z", "DomeLight_1")[0] == "Y"   # world-aligned texture
    assert dome_orientation([r], "Z", "DomeLight")[0] is None
    from usdibl.errors import StageError

    with pytest.raises(StageError, match="dome schema"):
        dome_orientation([r], "Y", "DomeLight_2")


@pytest.mark.parametrize("up_axis", ["Y", "Z"])
def test_spatial_far_field_and_single_probe_domes_of_both_schemas(texture, up_axis):
    from usdibl.usd.spatial_layer import write_farfield_layer, write_single_probe_layer
    from usdibl_hydra import radiance_along

    folder, img = texture
    pose = np.eye(4)
    pose[:3, :3] = (C if up_axis == "Z" else np.eye(3)) @ Rotation.from_rotvec([0.0, 0.9, 0.0]).as_matrix()
    d = _dirs(2000, 4)
    got = {}
    for schema in ("DomeLight_1", "DomeLight"):
        ff = write_farfield_layer(folder / f"ff_{up_axis}_{schema}.usda", "./textures/sky.exr", [],
                                  Provenance(command="t"), up_axis=up_axis, dome_schema=schema)
        sp = write_single_probe_layer(folder / f"sp_{up_axis}_{schema}.usda", "./textures/sky.exr", pose,
                                      Provenance(command="t"), up_axis=up_axis, dome_schema=schema)
        stage = Usd.Stage.Open(str(sp))
        assert stage.GetPrimAtPath("/World/Lighting/Probe").GetTypeName() == schema
        got[schema] = [radiance_along(p, np.zeros_like(d), d, spp=1, max_depth=1) for p in (ff, sp)]
    for a, b in zip(got["DomeLight_1"], got["DomeLight"]):
        assert np.mean(np.all(np.isclose(a, b, rtol=1e-6), axis=1)) > 0.99
    # the far field is world-aligned: its texture's +Y is world +Y whatever the up axis
    far_err = float(np.mean(np.abs(got["DomeLight"][0] / _radiance(d) - 1)))
    assert far_err < 0.03, far_err   # nearest 64 x 32 texel vs the analytic sky: measured 2.6%
    # the single probe turns its texture by the pose: the texture's +Y (sky) is the stage's up
    up = np.array([[0.0, 0.0, 1.0]]) if up_axis == "Z" else np.array([[0.0, 1.0, 0.0]])
    sky = radiance_along(folder / f"sp_{up_axis}_DomeLight.usda", np.zeros((1, 3)), up, spp=1, max_depth=1)
    np.testing.assert_allclose(sky[0], _radiance(np.array([0.0, 1.0, 0.0])), rtol=0.05)


def test_spatial_settings_take_the_dome_schema():
    from usdibl.errors import SettingsError
    from usdibl.spatial.spatial_stage import SpatialSettings

    assert "dome_schema" not in SpatialSettings().as_dict()   # default layers record nothing new
    assert SpatialSettings(dome_schema="DomeLight").as_dict()["dome_schema"] == "DomeLight"
    with pytest.raises(SettingsError, match="--dome-schema"):
        SpatialSettings(dome_schema="Dome")


def test_spatial_cli_passes_the_dome_schema(tmp_path, monkeypatch):
    import usdibl.spatial.spatial_stage as spatial_stage
    from usdibl.cli import main
    from usdibl_samples.environment import write_environment_capture

    cap = write_environment_capture(np.ones((8, 16, 3), np.float32), tmp_path / "cap", frames=range(1, 2), size=16,
                                    supersample=1)
    seen = {}

    def fake_run(capture, out, settings, **kw):
        seen["schema"] = settings.dome_schema
        raise SystemExit(0)

    monkeypatch.setattr(spatial_stage, "run_spatial", fake_run)
    with pytest.raises(SystemExit):
        main(["spatial", str(cap.manifest), "-o", str(tmp_path / "out"), "--dome-schema", "DomeLight"])
    assert seen["schema"] == "DomeLight"
