"""Reflectance estimation (usdibl.spatial.reflectance): rho = pi L / E against known E."""
from __future__ import annotations

import numpy as np
import pytest

import usdibl  # noqa: F401
from usdibl.spatial.geometry import SurfaceMesh, rectangle_mesh
from usdibl.spatial.light import AreaLight
from usdibl.spatial.reflectance import FLAG_ABOVE_ONE, CONFIDENCE_CHANNELS, estimate_reflectance
from usdibl.spatial.reproject import build_atlas

#: the closed test box: x, z in [-1, 1], y in [0, 2]
LO, HI = np.array([-1.0, 0.0, -1.0]), np.array([1.0, 2.0, 1.0])
LIGHT_HALF = 0.25  # the ceiling light is 0.5 x 0.5 m, at the ceiling's centre, emitting down


def box_meshes(lo=LO, hi=HI) -> list[SurfaceMesh]:
    """The six faces of a box, wound so their normals point inside."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    w, h, d = x1 - x0, y1 - y0, z1 - z0
    faces = {"floor": ((x0, y0, z1), (w, 0, 0), (0, 0, -d)), "ceiling": ((x0, y1, z0), (w, 0, 0), (0, 0, d)),
             "wall_nx": ((x0, y0, z1), (0, 0, -d), (0, h, 0)), "wall_px": ((x1, y0, z0), (0, 0, d), (0, h, 0)),
             "wall_nz": ((x0, y0, z0), (w, 0, 0), (0, h, 0)), "wall_pz": ((x1, y0, z1), (-w, 0, 0), (0, h, 0))}
    out = []
    for name, (o, u, v) in faces.items():
        p, f = rectangle_mesh(o, u, v)
        out.append(SurfaceMesh(name, p, f))
    return out


def ceiling_light(radiance: float, y: float = 1.998) -> AreaLight:
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, -1], [0, 1, 0], [0, y, 0]
    return AreaLight(name="L", world_from_light=m, width=2 * LIGHT_HALF, height=2 * LIGHT_HALF,
                     radiance=np.full(3, radiance, np.float32))


def _corner_factor(a, b, h):
    """View factor from a point to a parallel rectangle a x b with one corner above it (signed a, b)."""
    A, B = np.abs(a) / h, np.abs(b) / h
    sa, sb = np.sqrt(1 + A * A), np.sqrt(1 + B * B)
    f = (A / sa * np.arctan(B / sa) + B / sb * np.arctan(A / sb)) / (2 * np.pi)
    return np.sign(a) * np.sign(b) * f


def rect_view_factor(px, pz, h):
    """View factor from floor points (px, pz) up to the centred ceiling light at height h."""
    x0, x1, z0, z1 = -LIGHT_HALF - px, LIGHT_HALF - px, -LIGHT_HALF - pz, LIGHT_HALF - pz
    return (_corner_factor(x1, z1, h) - _corner_factor(x0, z1, h) - _corner_factor(x1, z0, h)
            + _corner_factor(x0, z0, h))


def test_closed_uniform_box_under_one_light_has_the_analytic_irradiance_and_albedo():
    """Walls of radiance L0 all round and a light of radiance Ll: on the floor E = pi L0 (1 - F) +
    pi Ll F (F the point-to-light view factor, exact); a floor of albedo 0.4 gives rho 0.4."""
    L0, Ll, rho_true = 1.0, 25.0, 0.4
    atlases = [build_atlas(m, 0.1) for m in box_meshes()]
    light = ceiling_light(Ll)
    floor = next(i for i, a in enumerate(atlases) if a.name == "floor")
    fa = atlases[floor]
    idx = np.nonzero(fa.chart)
    pts = fa.texel_world[idx].astype(np.float64)
    F = rect_view_factor(pts[:, 0], pts[:, 2], 1.998)
    e_true = np.pi * L0 * (1 - F) + np.pi * Ll * F
    rads = [np.full((a.height, a.width, 3), L0, np.float32) for a in atlases]
    rads[floor][idx] = (rho_true * e_true / np.pi)[:, None]
    res = estimate_reflectance(atlases, rads, [light], viewpoints=[[0.0, 1.0, 0.0]], seed=3)
    tx = res.textures[floor]
    e = tx.irradiance[idx].astype(np.float64).mean(axis=1)
    rel = np.abs(e / e_true - 1)
    assert np.median(rel) < 0.01 and rel.max() < 0.05, (np.median(rel), rel.max())
    rho = tx.reflectance[idx].astype(np.float64)
    assert abs(np.median(rho) - rho_true) < 0.004 and np.abs(rho - rho_true).max() < 0.03
    # the floor is in range; the ceiling's texels behind the light are hidden, not out of range;
    # a wall radiating 3 pi x what a white wall would cannot be passive: counted and flagged
    assert tx.stats["out_of_range"] == 0
    ceiling = res.stats["meshes"]["ceiling"]
    assert ceiling["hidden"] == pytest.approx((2 * LIGHT_HALF / 0.1) ** 2, rel=0.3) and ceiling["unlit"] == 0
    wall = next(i for i, a in enumerate(atlases) if a.name == "wall_px")
    rads[wall] = rads[wall] * 3 * np.pi
    res2 = estimate_reflectance(atlases, rads, [light], viewpoints=[[0.0, 1.0, 0.0]], seed=3)
    wt = res2.textures[wall]
    assert res2.stats["above_one"] == wt.stats["texels"] == int(atlases[wall].chart.sum())
    assert np.all(wt.flags[atlases[wall].chart] & FLAG_ABOVE_ONE) and wt.reflectance.max() <= 1.0
    assert wt.confidence().shape == (*wt.flags.shape, len(CONFIDENCE_CHANNELS))


def test_a_dark_box_sees_only_the_light_and_the_far_field_through_an_opening():
    """Black walls: E is the light alone (pi Ll F); with the ceiling removed the uniform far field
    L_f adds pi L_f (1 - F_light) ... measured against the open-top analytic value on the floor."""
    Ll, Lf = 25.0, 2.0
    meshes = [m for m in box_meshes() if m.name != "ceiling"]
    atlases = [build_atlas(m, 0.2) for m in meshes]
    light = ceiling_light(Ll)
    rads = [np.zeros((a.height, a.width, 3), np.float32) for a in atlases]
    fa = atlases[0]
    idx = np.nonzero(fa.chart)
    pts = fa.texel_world[idx].astype(np.float64)
    F_light = rect_view_factor(pts[:, 0], pts[:, 2], 1.998)

    def f_square(px, pz, half, h):   # the 2 x 2 m open top at height h
        x0, x1, z0, z1 = -half - px, half - px, -half - pz, half - pz
        return (_corner_factor(x1, z1, h) - _corner_factor(x0, z1, h) - _corner_factor(x1, z0, h)
                + _corner_factor(x0, z0, h))
    F_top = f_square(pts[:, 0], pts[:, 2], 1.0, 2.0)
    ff = np.full((32, 64, 3), Lf, np.float32)
    # the light hides a little more of the sky than F_light (it is 2 mm lower): negligible here
    e_true = np.pi * Ll * F_light + np.pi * Lf * (F_top - F_light)
    errs = {}
    for k in (8, 16):   # a 20% opening is the hemisphere estimator's hard case: noise ~ 1 / k
        res = estimate_reflectance(atlases, rads, [light], far_field=ff, viewpoints=[[0.0, 1.0, 0.0]], seed=5,
                                   hemisphere=k)
        tx = res.textures[0]
        rel = np.abs(tx.irradiance[idx].astype(np.float64).mean(axis=1) / e_true - 1)
        errs[k] = np.median(rel)
        # the reported relative std is an honest (upper-bound) error bar
        assert np.median(rel) < 1.5 * np.median(tx.irradiance_rel_std[idx])
    assert errs[16] < 0.025 and errs[16] < 0.7 * errs[8], errs
    # black walls and floor: reflectance 0, none flagged
    assert res.stats["out_of_range"] == 0 and res.textures[0].reflectance.max() == 0.0


def test_bad_inputs_are_refused():
    atlases = [build_atlas(box_meshes()[0], 0.2)]
    with pytest.raises(ValueError, match="does not match"):
        estimate_reflectance(atlases, [np.zeros((3, 3, 3), np.float32)], [])
    with pytest.raises(ValueError, match="no atlas"):
        estimate_reflectance([], [], [])


# ---------------------------------------------------------------------------------------------
# the lit room (usdibl_samples.lit_room): albedos known, radiance path traced by usdibl_hydra

#: the lit-room capture the tests share: 8 lat-long probes, 64 x 32, 16 paths per pixel (~8 s)
LIT_RES, LIT_SPP = 64, 16


def lit_capture(base) -> "Path":
    """The shared lit-room capture under the session's base temp (made once, reused)."""
    from usdibl_samples.lit_room import lit_room

    out = base / "lit_room_capture"
    if not (out / "capture.json").is_file():
        lit_room(out, res=LIT_RES, spp=LIT_SPP, seed=0)
    return out


def truth_lights():
    from usdibl_samples.lit_room import default_lit_room

    out = []
    for lt in default_lit_room().lights:
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, -1], [0, 1, 0], lt.centre
        out.append(AreaLight(name=lt.name, world_from_light=m, width=lt.width, height=lt.height,
                             radiance=np.asarray(lt.radiance, np.float32)))
    return out


@pytest.fixture(scope="module")
def lit_reprojection(tmp_path_factory):
    """(capture, reprojection phase) of the lit room on its true meshes with its true lights:
    the reflectance step alone, whatever the light extraction makes of the room."""
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial import spatial_stage as ss

    cap_dir = lit_capture(tmp_path_factory.getbasetemp())
    cap = load_capture(cap_dir)
    st = ss.SpatialSettings(user_geometry=str(cap_dir / "truth.usda"))
    inputs = ss.read_inputs(st, None)
    sp = ss.samples_phase(cap, st)
    vol = ss.volume_phase(cap, sp.samples, st, inputs)
    gp = ss.geometry_phase(cap, None, vol.volume, st, inputs)
    rp = ss.reprojection_phase(cap, sp.samples, gp.geometry, truth_lights(), st, edited=True)
    return cap, rp


def texel_albedo_errors(atlases, textures):
    """Per mesh: signed relative error (channel mean) of rho on its unflagged texels vs the truth."""
    from usdibl_samples.lit_room import albedo_at, default_lit_room

    room = default_lit_room()
    out = {}
    for a, t in zip(atlases, textures):
        s = room.surface(a.name)
        ok = a.chart & (t.flags == 0)
        x = a.texel_world[ok].astype(np.float64)
        along = (x - np.asarray(s.origin)) @ np.asarray(s.u) / np.dot(s.u, s.u)
        out[a.name] = (t.reflectance[ok] / albedo_at(s, along) - 1).mean(axis=1)
    return out


def test_lit_room_reflectance_on_the_walls_is_within_five_percent(lit_reprojection):
    """Issue 15's target: median reflectance error on the walls under 5% (with interreflection,
    which one gather over the measured radiance accounts for); out-of-range texels reported."""
    from usdibl.spatial.reflectance import HALO_TEXELS

    cap, rp = lit_reprojection
    tex = rp.reprojection.textures
    res = estimate_reflectance(rp.atlases, [t.radiance for t in tex], truth_lights(),
                               variance=[t.variance for t in tex], count=[t.count for t in tex],
                               viewpoints=cap.probe.world_from_probe()[:, :3, 3],
                               halo_margin=HALO_TEXELS * rp.texel)
    errs = texel_albedo_errors(rp.atlases, res.textures)
    walls = np.concatenate([errs[n] for n in ("wall_nx", "wall_px", "wall_nz", "wall_pz")])
    everything = np.concatenate(list(errs.values()))
    # measured (64 x 32 panoramas, 16 paths/px, 2-3 samples per 11.8 cm texel): walls 4.5%, all 4.4%
    assert np.median(np.abs(walls)) < 0.05, {k: float(np.median(np.abs(v))) for k, v in errs.items()}
    assert np.median(np.abs(everything)) < 0.06
    # no systematic error (measured within 1.4% on every surface): the gather is complete
    for name, e in errs.items():
        assert abs(np.median(e)) < 0.025, (name, float(np.median(e)))
    # the out-of-range texels are counted (noise pushes a few bright texels over 1) and few
    assert 0 <= res.stats["out_of_range"] < 0.03 * res.stats["texels"]
    # the halo (surface within a texel of a light) is only on the ceiling the lights hang from
    assert res.stats["meshes"]["ceiling"]["halo"] == res.stats["halo"] > 0


@pytest.fixture(scope="module")
def lit_spatial_both(tmp_path_factory):
    """``run_spatial --surfaces both --user-geometry truth.usda`` on the lit room (lights extracted)."""
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    cap_dir = lit_capture(tmp_path_factory.getbasetemp())
    out = tmp_path_factory.mktemp("lit_spatial") / "out"
    res = run_spatial(load_capture(cap_dir), out, SpatialSettings(user_geometry=str(cap_dir / "truth.usda"),
                                                                  surfaces="both"))
    return cap_dir, out, res


def _bound(stage, prim_path):
    from pxr import UsdShade

    mat, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(prim_path)).ComputeBoundMaterial()
    return mat


def test_surfaces_both_is_a_variant_set_that_switches_every_material(lit_spatial_both):
    from pxr import Usd, UsdShade

    _, out, res = lit_spatial_both
    stage = Usd.Stage.Open(str(out / "spatial.usda"))
    vset = stage.GetPrimAtPath("/World/Geometry").GetVariantSets().GetVariantSet("surfaces")
    assert vset.GetVariantNames() == ["emissive", "reflectance"] and vset.GetVariantSelection() == "emissive"
    meshes = [m.name for m in res.geometry.meshes]
    assert sorted(meshes) == ["ceiling", "floor", "wall_nx", "wall_nz", "wall_px", "wall_pz"]
    for name in meshes:
        assert _bound(stage, f"/World/Geometry/{name}").GetPath() == f"/World/Geometry/Materials/{name}"
    vset.SetVariantSelection("reflectance")
    report = res.report["reflectance"]
    for name in meshes:
        mat = _bound(stage, f"/World/Geometry/{name}")
        assert mat.GetPath() == f"/World/Geometry/ReflectanceMaterials/{name}"
        pbr = UsdShade.Shader(stage.GetPrimAtPath(mat.GetPath().AppendChild("PreviewSurface")))
        src = pbr.GetInput("diffuseColor").GetConnectedSources()[0][0].source
        f = UsdShade.Shader(src.GetPrim()).GetInput("file").Get()
        assert f.path == f"./textures/{name}.reflectance.exr" and (out / "textures" / f"{name}.reflectance.exr").is_file()
        em = pbr.GetInput("emissiveColor")
        if em.HasConnectedSource():   # a light the extraction missed stays as residual emission
            ef = UsdShade.Shader(em.GetConnectedSources()[0][0].source.GetPrim()).GetInput("file").Get()
            assert ef.path == f"./textures/{name}.residual_emission.exr" and (out / ef.path).is_file()
            assert report["meshes"][name]["out_of_range"] > 0 and report["meshes"][name]["residual_emission_share"] > 0
        else:
            assert tuple(em.Get()) == (0, 0, 0)
        prim = stage.GetPrimAtPath(f"/World/Geometry/{name}")
        conf = prim.GetAttribute("usdibl:reflectance:confidenceFile").Get()
        assert (out / conf.path).is_file()
        import json
        counts = json.loads(prim.GetCustomDataByKey("usdibl:reflectance"))
        assert counts["out_of_range"] == report["meshes"][name]["out_of_range"]
    assert report["out_of_range"] == sum(m["out_of_range"] for m in report["meshes"].values())


#: The lit room's constant-albedo surfaces. Fifth session: the 0.4 m panel Light_b, missed before
#: and now found by the ray-convergence seeds at this test's 64 px, is extracted 17 % too large
#: (0.436 x 0.430 m: edges 1.8 cm out, where a pixel spans about 20 cm) at the right radiance.
#: Eighth session: with the coverage extent on the 0.6 m panel Light_a, 9.5 px across, came out
#: +6.8 % (floor -5.6 / -5.2 / -4.8 %, wall_px -4.0 / -4.7 / -5.3, wall_nx -5.3 %: strict xfails).
#: Ninth session (H1, tests/spatial/test_extent_scales.py): not the pixel count: its plane was
#: fitted 3.1 cm behind the ceiling, where its coverage reads the solid angle it fills (1.068 of
#: its area; 0.989 on the true plane), and seating moved it onto the ceiling keeping its size.
#: Seated with its extent scaled by the views' distance it is 0.992 of its area: floor -1.9 / -1.4
#: / -0.9 %, ceiling -2.1 / -1.1 / -1.5, wall_px 0.0 / -0.3 / -1.1, wall_nz -2.3 / -1.7 / -1.7,
#: wall_nx -4.6 / -3.8 / -3.7 (Light_b still 1.17: its views disagree, spread 0.17).
LIT_SURFACES = ("floor", "ceiling", "wall_px", "wall_nz", "wall_nx")


@pytest.mark.parametrize("name", LIT_SURFACES)
def test_the_whole_spatial_stage_recovers_the_lit_rooms_albedos(lit_spatial_both, name):
    """Through the extracted lights (the pipeline as a user runs it): each constant-albedo
    surface's median rho within 5% of the truth per channel (LIT_SURFACES: the measured numbers)."""
    from usdibl_samples.lit_room import default_lit_room

    _, _, res = lit_spatial_both
    meshes = res.report["reflectance"]["meshes"]
    plain = {s.name: s for s in default_lit_room().surfaces if not s.stripes}
    assert set(plain) == set(LIT_SURFACES)
    got = np.asarray(meshes[name]["median_reflectance"])
    assert np.all(np.abs(got / np.asarray(plain[name].albedo) - 1) < 0.05), (name, got.tolist(), plain[name].albedo)


def test_a_render_of_the_reflectance_surfaces_reproduces_the_captured_walls(lit_spatial_both, tmp_path):
    """usdibl_hydra renders the reflectance variant (lit by the extracted lights, the bounce
    computed by the renderer) from a probe position: the walls' radiance matches the capture."""
    from usdibl.capture.frames import read_image
    from usdibl_hydra import radiance_along
    from usdibl_samples.lit_room import latlong_dirs

    cap_dir, out, _ = lit_spatial_both
    view = tmp_path / "reflectance_view.usda"
    view.write_text('#usda 1.0\n(\n    subLayers = [@%s@]\n)\nover "World"\n{\n    over "Geometry" (\n'
                    '        variants = {\n            string surfaces = "reflectance"\n        }\n    )\n    {\n'
                    '    }\n}\n' % (out / "spatial.usda").as_posix())
    captured = read_image(cap_dir / "probe" / "probe.1001.exr").astype(np.float64)
    h, w = captured.shape[:2]
    d = latlong_dirs(w, 1).reshape(-1, 3)
    o = np.broadcast_to([-0.5, 0.8, -0.5], d.shape)   # probe 1001 (the grid's first position)
    rendered = radiance_along(str(view), o, d, spp=64, max_depth=12, seed=1).reshape(h, w, 3)
    lum_c, lum_r = captured.mean(axis=2), rendered.mean(axis=2)
    # the walls and floor: below the top third of the panorama (the ceiling, its lights and their
    # rims, where even the emissive variant renders 7% over the capture: the extracted light's
    # shape against the capture's pixel footprints)
    walls = np.zeros_like(lum_c, dtype=bool)
    walls[h // 3:] = True
    walls &= lum_c < 5.0
    ratio = lum_r[walls].sum() / lum_c[walls].sum()
    per_pixel = np.median(np.abs(lum_r[walls] / lum_c[walls] - 1))
    print(f"reflectance render / capture on the walls: total {ratio:.4f}, median per pixel {per_pixel:.4f}")
    # measured (one light extracted, the other kept as residual emission): total 0.9955 (the
    # emissive variant 0.9985); per pixel 21%: the 16-path capture's noise and the render's
    # emissive patch, which a path tracer finds only by BSDF sampling
    assert abs(ratio - 1) < 0.03 and per_pixel < 0.3, (ratio, per_pixel)


def test_the_geometry_writer_modes_and_bad_requests(tmp_path):
    """reflectance alone binds the reflectance material directly (no variant set); a mesh without
    its reflectance texture, an unknown mode and a bad --surfaces are refused."""
    from dataclasses import replace

    from pxr import Usd

    from usdibl.errors import SettingsError, StageError
    from usdibl.spatial.spatial_stage import SpatialSettings
    from usdibl.usd.geometry_layer import TexturedMeshSpec, write_geometry_layer
    from usdibl.usd.stage import Provenance

    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float)
    st = np.array([[0, 0], [1, 0], [1, 1]], float)
    spec = TexturedMeshSpec("wall", pts, np.array([[0, 1, 2]]), st, "./textures/wall.exr",
                            reflectance="./textures/wall.reflectance.exr",
                            reflectance_confidence="./textures/wall.reflectance_confidence.exr",
                            reflectance_stats={"out_of_range": 3})
    prov = Provenance(command="test")
    path = write_geometry_layer(tmp_path / "g.usda", [spec], prov, surfaces="reflectance")
    stage = Usd.Stage.Open(str(path))
    assert not stage.GetPrimAtPath("/World/Geometry").GetVariantSets().HasVariantSet("surfaces")
    assert _bound(stage, "/World/Geometry/wall").GetPath() == "/World/Geometry/ReflectanceMaterials/wall"
    assert not stage.GetPrimAtPath("/World/Geometry/Materials/wall")
    emissive = write_geometry_layer(tmp_path / "e.usda", [spec], prov)
    assert not Usd.Stage.Open(str(emissive)).GetPrimAtPath("/World/Geometry/ReflectanceMaterials")
    with pytest.raises(StageError, match="no reflectance texture"):
        write_geometry_layer(tmp_path / "x.usda", [replace(spec, reflectance=None)], prov, surfaces="both")
    with pytest.raises(StageError, match="surfaces must be one of"):
        write_geometry_layer(tmp_path / "y.usda", [spec], prov, surfaces="glossy")
    with pytest.raises(SettingsError, match="--surfaces"):
        SpatialSettings(surfaces="glossy")
