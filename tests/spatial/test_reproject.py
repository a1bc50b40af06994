"""Reprojection: xatlas atlases, Embree casting, robust per-texel means, pull-push, light halos,
emitters, lights on their surfaces, the far field and the texture files."""
from __future__ import annotations

import numpy as np
import pytest

import usdibl  # noqa: F401
from usdibl.spatial.farfield import escape_mask, far_field_dome
from usdibl.spatial.geometry import GeometryError, SurfaceMesh, rectangle_mesh
from usdibl.spatial.light import AreaLight
from usdibl.spatial.reproject import (HIT_LIGHT, HIT_MESH, HIT_NONE, Caster, build_atlas,
                                      lights_from_textures, pull_push, reproject, robust_means, seat_lights,
                                      write_surface_texture)

_LUM = np.array([0.2126, 0.7152, 0.0722])


def _plane(size=2.0, name="floor"):
    """A size x size floor at y = 0 facing +Y (u = +X, v = -Z)."""
    pts, tri = rectangle_mesh([-size / 2, 0, size / 2], [size, 0, 0], [0, 0, -size])
    return SurfaceMesh(name, pts, tri, "room")


def _pattern(p):
    return (1.0 + 0.5 * np.sin(2 * np.pi * p[:, 0] / 0.8) * np.cos(2 * np.pi * p[:, 2] / 0.6))[:, None] * [1.0, 0.8, 0.6]


def _rays_to(points, origins):
    o = origins[np.arange(len(points)) % len(origins)]
    d = points - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_atlas_follows_the_texel_size_and_covers_the_mesh():
    a = build_atlas(_plane(2.0), 0.05)
    assert 40 <= a.width <= 48 and 40 <= a.height <= 48  # 2 m / 5 cm plus padding
    assert a.chart.sum() * 0.05 ** 2 == pytest.approx(4.0, rel=0.12)
    assert np.all((a.uv >= 0) & (a.uv <= 1))
    # texel world positions lie on the plane, inside it
    w = a.texel_world[a.chart]
    assert np.allclose(w[:, 1], 0.0) and np.all(np.abs(w[:, [0, 2]]) <= 1.0 + 1e-6)
    st = a.st
    assert np.allclose(st[:, 1], 1.0 - a.uv[:, 1])


def test_a_degenerate_atlas_is_a_clear_error():
    m = SurfaceMesh("flat", np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]], np.int32),
                    "user", source="user.usda:/W/flat")
    with pytest.raises(GeometryError, match=r"'flat' \(user\.usda:/W/flat\): every triangle has zero area"):
        build_atlas(m, 0.05)


def test_robust_means_reject_outliers_by_median_and_mad():
    keys = np.array([0] * 6 + [1] * 2)
    rgb = np.array([[1, 1, 1]] * 5 + [[100, 100, 100]] + [[2, 2, 2], [4, 4, 4]], dtype=float)
    r = robust_means(keys, rgb, np.ones(8), 3)
    assert r["rejected"] == 1
    assert np.allclose(r["mean"][0], 1.0) and r["count"][0] == 5
    assert np.allclose(r["mean"][1], 3.0) and r["count"][1] == 2  # too few to judge: kept
    assert r["count"][2] == 0 and r["weight"][2] == 0


def test_pull_push_keeps_observed_texels_and_fills_holes_smoothly():
    img = np.zeros((16, 16, 3))
    w = np.zeros((16, 16))
    img[:, :8] = 1.0
    img[:, 8:] = 3.0
    w[::3, ::3] = 1.0
    out = pull_push(img, w)
    assert np.allclose(out[w > 0], img[w > 0])
    assert np.all(out >= 1.0 - 1e-6) and np.all(out <= 3.0 + 1e-6)
    assert out[8, 1, 0] < 1.5 and out[8, 14, 0] > 2.5
    assert np.allclose(pull_push(np.full((5, 7, 3), 2.0), np.eye(5, 7)), 2.0)


def test_reprojection_recovers_a_known_texture_and_rejects_glints():
    rng = np.random.default_rng(0)
    mesh = _plane(2.0)
    atlas = build_atlas(mesh, 0.05)
    origins = np.array([[x, 1.2, z] for x in (-0.6, 0.0, 0.6) for z in (-0.6, 0.0, 0.6)])
    targets = np.c_[rng.uniform(-0.95, 0.95, 60000), np.zeros(60000), rng.uniform(-0.95, 0.95, 60000)]
    o, d = _rays_to(targets, origins)
    rad = _pattern(targets).astype(np.float32)
    glint = rng.random(len(rad)) < 0.03
    rad[glint] *= 40.0  # specular glints / occluder edges
    rep = reproject([atlas], [], o, d, rad, frames=np.arange(len(o)) % len(origins))
    tex = rep.textures[0]
    assert rep.stats["rejected_outliers"] >= 0.8 * glint.sum()
    sel = tex.observed & atlas.chart
    truth = _pattern(atlas.texel_world[sel].astype(np.float64))
    err = np.abs(tex.radiance[sel] @ _LUM - truth @ _LUM) / (truth @ _LUM)
    assert np.median(err) < 0.03
    assert tex.probes[sel].max() <= len(origins) and tex.count[sel].min() >= 1
    assert np.all(np.isfinite(tex.radiance)) and tex.confidence().shape == tex.radiance.shape[:2] + (4,)
    assert np.all(tex.variance[sel] >= 0)


def test_samples_in_a_lights_pixel_footprint_do_not_paint_a_halo():
    rng = np.random.default_rng(1)
    atlas = build_atlas(_plane(2.0, "ceiling_like"), 0.04)
    # a 0.4 m light 2 mm above the plane, emitting up (towards the "room" above)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, 1], [0, -1, 0], [0, 0.002, 0]
    light = AreaLight(name="L", world_from_light=m, width=0.4, height=0.4,
                      radiance=np.full(3, 1000.0, np.float32))
    origins = np.array([[0.3, 1.0, 0.2], [-0.4, 1.1, -0.3]])
    targets = np.c_[rng.uniform(-0.9, 0.9, 40000), np.zeros(40000), rng.uniform(-0.9, 0.9, 40000)]
    o, d = _rays_to(targets, origins)
    # the panorama's pixel filter: samples within 1.5 cm (about half a pixel here) outside the light edge
    # carry its radiance
    edge = np.hypot(np.maximum(np.abs(targets[:, 0]) - 0.2, 0), np.maximum(np.abs(targets[:, 2]) - 0.2, 0))
    rad = np.repeat(np.where(((edge > 0) & (edge < 0.015))[:, None], 500.0, 1.0), 3, axis=1).astype(np.float32)
    sa = np.full(len(o), (2 * np.pi / 256) ** 2)  # pixels of a 256-wide panorama: 2.5 cm at 1 m
    rep = reproject([atlas], [light], o, d, rad, solid_angle=sa)
    assert rep.stats["light_halo_dropped"] > 0.8 * ((edge > 0) & (edge < 0.015)).sum()
    assert (rep.hits.kind == HIT_LIGHT).sum() > 1000
    tex = rep.textures[0]
    y = tex.radiance[atlas.chart] @ _LUM
    assert y.max() < 2.0  # no halo painted on the surface
    assert rep.light_stats[0]["samples"] > 1000


def test_emitters_on_textures_become_lights_with_their_energy():
    atlas = build_atlas(_plane(2.0), 0.02)
    rad = np.ones((atlas.height, atlas.width, 3), np.float32)
    w = atlas.texel_world
    hot = atlas.chart & (np.abs(w[..., 0] - 0.3) < 0.2) & (np.abs(w[..., 2] + 0.1) < 0.15)
    rad[hot] = 800.0
    from usdibl.spatial.reproject import SurfaceTexture

    z = np.zeros((atlas.height, atlas.width), np.float32)
    tex = SurfaceTexture("floor", rad, z + 1, z + 1, z, z + 3, atlas.chart.copy())
    lights, texs = lights_from_textures([atlas], [tex])
    assert len(lights) == 1
    L = lights[0]
    assert L.width * L.height == pytest.approx(0.4 * 0.3, rel=0.2)
    power = float(L.radiance @ _LUM) * L.area
    assert power == pytest.approx((800.0 - 1.0) * 0.12, rel=0.15)
    assert np.allclose(L.emission_direction, [0, 1, 0], atol=1e-6)
    assert texs[0].radiance[hot].max() < 2.0  # refilled from around it


def test_lights_are_seated_in_front_of_their_surface():
    atlas = build_atlas(_plane(2.0), 0.1)
    m = np.eye(4)
    tilt = np.radians(1.5)
    z = np.array([0.0, -np.cos(tilt), np.sin(tilt)])  # local +Z = -emission: emits up, tilted 1.5 degrees
    x = np.array([1.0, 0.0, 0.0])
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, [0.1, -0.004, 0.0]  # 4 mm behind
    seated, moves = seat_lights([AreaLight(name="L", world_from_light=m, width=0.6, height=0.6)], [atlas], tolerance=0.05)
    s = seated[0]
    assert moves and s.world_from_light[1, 3] == pytest.approx(0.002, abs=1e-6)
    assert np.allclose(s.emission_direction, [0, 1, 0], atol=1e-9)
    assert np.all(s.corners[:, 1] > 0.0)


@pytest.mark.parametrize("tilt_deg,size,seated_flat", [(12.0, 0.6, True), (14.5, 0.6, True), (16.0, 0.1, False),
                                                      (16.0, 0.6, True), (30.0, 0.6, True), (50.0, 0.6, False)])
def test_a_panel_on_its_surface_is_seated_flat(tilt_deg, size, seated_flat):
    """The take room's strip and accent came out 11-12 degrees off their ceiling: within the
    extraction's face snap (15 degrees) a panel is turned flat. Beyond it a panel is flattened
    only when, left tilted, its rim would pass through the surface by more than the tolerance
    (a 0.6 m panel: 0.42 m x sin 16 = 12 cm > 5 cm; a 0.1 m one: 2 cm), up to 45 degrees."""
    atlas = build_atlas(_plane(2.0), 0.1)
    m = np.eye(4)
    tilt = np.radians(tilt_deg)
    z = np.array([0.0, -np.cos(tilt), np.sin(tilt)])
    x = np.array([1.0, 0.0, 0.0])
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, [0.1, -0.004, 0.0]
    light = AreaLight(name="L", world_from_light=m, width=size, height=size)
    seated, moves = seat_lights([light], [atlas], tolerance=0.05)
    up = float(seated[0].emission_direction @ np.array([0.0, 1.0, 0.0]))
    if seated_flat:
        assert up == pytest.approx(1.0, abs=1e-9) and moves[0]["tilt_removed_deg"] == pytest.approx(tilt_deg, abs=1e-6)
        assert np.all(seated[0].corners[:, 1] > 0.0)        # whole, in front of its surface
    else:
        assert up == pytest.approx(np.cos(tilt), abs=1e-9)


def test_caster_reports_meshes_lights_and_escapes():
    atlas = build_atlas(_plane(2.0), 0.1)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, 1], [0, -1, 0], [0.5, 1.0, 0.5]  # horizontal
    c = Caster([atlas], [AreaLight(name="L", world_from_light=m, width=0.2, height=0.2)])
    h = c.cast(np.array([[0.0, 0.5, 0.0], [0.5, 0.5, 0.5], [0.0, 0.5, 0.0]]),
               np.array([[0, -1.0, 0], [0, 1.0, 0], [0, 1.0, 0]]))
    assert h.kind.tolist() == [HIT_MESH, HIT_LIGHT, HIT_NONE]
    assert h.distance[0] == pytest.approx(0.5) and h.cos[0] == pytest.approx(1.0)


def test_far_field_keeps_what_left_and_masks_what_cannot_leave():
    m = escape_mask(64, [{"normal_out": [1.0, 0.0, 0.0]}])
    from usdibl.probe.latlong import latlong_directions

    d = latlong_directions(64, 32, np.float64)
    assert np.array_equal(m, d[..., 0] > 0)
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(5000, 3))
    dirs[:, 0] = np.abs(dirs[:, 0]) + 0.3
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    rad = np.repeat((2.0 + dirs[:, 1:2]), 3, axis=1)
    ff = far_field_dome(dirs, rad, width=64, openings=[{"normal_out": [1.0, 0.0, 0.0]}])
    assert np.all(ff.image[~ff.mask] == 0)
    obs = ff.observed & ff.mask
    assert np.allclose(ff.image[obs][:, 0], 2.0 + d[obs][:, 1], atol=0.15)
    assert ff.stats["observed_sr"] > 0 and ff.stats["observed_outside_mask_sr"] == 0


def test_surface_textures_are_tiled_mipmapped_float_clamped_and_exact(tmp_path):
    import OpenImageIO as oiio

    img = np.random.default_rng(3).random((70, 90, 4)).astype(np.float32) * 1e4
    p = write_surface_texture(tmp_path / "t.exr", img)
    inp = oiio.ImageInput.open(str(p))
    spec = inp.spec()
    assert spec.tile_width == 64 and spec.format == oiio.TypeDesc("float")
    assert spec.get_string_attribute("wrapmodes") == "clamp,clamp"
    levels = 0
    while inp.seek_subimage(0, levels):
        levels += 1
    assert levels > 1
    inp.seek_subimage(0, 0)
    assert np.array_equal(np.asarray(inp.read_image("float")).reshape(img.shape), img)
    inp.close()
    img = img[..., :3].copy()
    p = write_surface_texture(tmp_path / "t3.exr", img)
    from usdibl.spatial.reproject import SurfaceTexture

    names = SurfaceTexture.CONFIDENCE_CHANNELS
    img = np.random.default_rng(4).random((70, 90, len(names))).astype(np.float32)
    c = write_surface_texture(tmp_path / "c.exr", img, channel_names=names)
    inp = oiio.ImageInput.open(str(c))
    assert tuple(inp.spec().channelnames) == names  # stored in the order written: alphabetical
    assert np.array_equal(np.asarray(inp.read_image("float")).reshape(img.shape), img)
    inp.close()


def test_fitted_meshes_that_hide_a_light_from_the_probes_are_dropped():
    from usdibl.spatial.geometry import box_meshes
    from usdibl.spatial.reproject import clear_lines_of_sight

    def box(name, lo, hi, kind="box"):
        bm = box_meshes(lo, hi, np.eye(3), inward=False)
        pts, faces, off = [], [], 0
        for p, f, _ in bm.values():
            pts.append(p)
            faces.append(f + off)
            off += len(p)
        return SurfaceMesh(name, np.concatenate(pts), np.concatenate(faces).astype(np.int32), kind)

    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, 1], [0, -1, 0], [-1.2, 2.998, -0.6]
    probes = np.array([[x, y, z] for x in (-0.75, 0, 0.75) for y in (0.75, 1.5, 2.25) for z in (-0.75, 0, 0.75)])
    junk = box("box_00", [-1.4, 2.6, -0.8], [-1.0, 2.9, -0.4])  # outliers under the light
    table = box("box_01", [-2.6, 0.0, -2.2], [-1.2, 0.75, -1.3])
    around = box("box_02", [-0.2, 1.3, -0.2], [0.2, 1.7, 0.2])  # encloses the centre probe
    user = box("mine", [-1.4, 2.6, -0.8], [-1.0, 2.9, -0.4], kind="user")
    kept, dropped = clear_lines_of_sight([junk, table, around, user], [AreaLight(name="L", world_from_light=m, width=0.6, height=0.6)], probes)
    assert [k.name for k in kept] == ["box_01", "mine"]
    assert {d["mesh"] for d in dropped} == {"box_00", "box_02"}
    assert "hides a light" in dropped[0]["reason"]


def test_a_fitted_box_that_touches_a_light_is_dropped():
    """Seed 14's case (room family): a small box straddling a hanging disk's plane, off its
    centre, hides too few lines of sight to be dropped for that but touches the light; a box
    beside the light just beyond LIGHT_CONTACT_M of the points on it is kept, and so is a table."""
    from usdibl.spatial.geometry import box_meshes
    from usdibl.spatial.reprojection.seating import LIGHT_CONTACT_M, clear_lines_of_sight

    def box(name, lo, hi):
        bm = box_meshes(lo, hi, np.eye(3), inward=False)
        pts, faces, off = [], [], 0
        for p, f, _ in bm.values():
            pts.append(p)
            faces.append(f + off)
            off += len(p)
        return SurfaceMesh(name, np.concatenate(pts), np.concatenate(faces).astype(np.int32), "box")

    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, 1], [0, -1, 0], [0.46, 3.27, 0.98]
    disk = AreaLight(shape="disk", name="L", world_from_light=m, radius=0.39)
    probes = np.array([[x, y, z] for x in (-0.75, 0, 0.75) for y in (0.75, 1.5, 2.25) for z in (-0.75, 0, 0.75)])
    touching = box("box_00", [0.53, 3.26, 0.93], [0.67, 3.33, 1.09])
    # the lines of sight aim at a 5 x 5 grid over 0.7 of the diameter: its outermost x is 0.678
    edge = 0.46 + 0.4 * 0.7 * 2 * 0.39
    beside = box("box_01", [edge + LIGHT_CONTACT_M + 0.01, 3.25, 0.93], [edge + LIGHT_CONTACT_M + 0.08, 3.33, 1.09])
    table = box("box_02", [-2.6, 0.0, -2.2], [-1.2, 0.75, -1.3])
    kept, dropped = clear_lines_of_sight([touching, beside, table], [disk], probes)
    assert [k.name for k in kept] == ["box_01", "box_02"]
    assert [d["mesh"] for d in dropped] == ["box_00"] and "touches a light" in dropped[0]["reason"]
