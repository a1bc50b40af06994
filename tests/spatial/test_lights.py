"""Light extraction from the focal volume, against the synthetic room's truth and synthetic volumes.

The room capture: 27 lat-long panoramas 256 x 128 on a 3 x 3 x 3 grid over 1.5 m (the sample
package's default layout), rendered 2 x 2 supersampled; once clean and once with sensor noise
(Poisson, gain 50 e-/unit, 3 e- read noise) and tracking noise (5 mm, 0.3 degrees per axis on the
manifest poses). The volume is planned as ``usdibl focal`` plans it: bounds 3 m along every ray,
voxel = one pixel's footprint at 2 m, 2 pi 2 / 256 = 4.9 cm.

Tolerances. The lights hang 1.0-2.3 m above the probes; a pixel there covers 2 pi d / 256 =
2.5-5.6 cm and the edges of a light are located to a fraction of that from thousands of rays
(measured: centre <= 2 mm, size <= 5 mm, normal <= 1 degree, radiance 0.00 %). Clean: centre
1 cm (a fifth of a voxel), size 1.5 cm (a quarter of the coarsest pixel footprint), normal 2
degrees, radiance 0.5 %. Noisy: tracking moves each ray by 5 mm + 0.3 degrees x 2.3 m = 17 mm,
so centre 2 cm, size 3 cm, normal 3 degrees; sensor noise is 0.6 % per sample at 500 nits and
averages out over the texels, radiance 1 %.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usdibl.errors import VolumeError
from usdibl.spatial.focal_volume import FocalVolume, GridSpec, build_focal_volume
from usdibl.spatial.lights import (
    LightSettings,
    extract_lights,
    luminance_threshold,
    region_pca,
    texel_to_light_local,
)

LUM = np.array([0.2126, 0.7152, 0.0722])


# ---------------------------------------------------------------------------------------------
# the room
def room_capture(tmp_path_factory, name: str, **kw) -> Path:
    """A spatial capture of the sample room, made once per session (shared with other modules)."""
    from usdibl_samples import captures

    out = tmp_path_factory.getbasetemp() / f"room_spatial_{name}"
    if not (out / "capture.json").is_file():
        captures.spatial(out, res=256, **kw)
    return out


def room_extraction(capture_dir: Path, settings: LightSettings = LightSettings()):
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.focal_stage import FocalSettings, panorama_width, plan_grid
    from usdibl.spatial.radiance_samples import radiance_samples

    cap = load_capture(capture_dir)
    samples = radiance_samples(cap)
    plan = plan_grid(samples, panorama_width(cap), FocalSettings(threads=2))
    volume = build_focal_volume(samples.origins, samples.dirs, samples.radiance, plan.grid, threads=2)
    return cap, samples, volume, extract_lights(volume, samples, settings)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return room_extraction(room_capture(tmp_path_factory, "clean"))


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    from usdibl_samples.render import Sensor

    path = room_capture(tmp_path_factory, "noisy", sensor=Sensor(gain=50.0, read_noise_e=3.0),
                        tracking_noise=(0.005, 0.3), seed=3)
    return room_extraction(path)


def _truth(cap) -> list[dict]:
    return json.loads((Path(cap.path).parent / "truth.json").read_text())["lights"]


def light_errors(light, truth: dict) -> dict[str, float]:
    """Centre error (m), size errors (m, matched to the truth's axes), normal angle (deg) and mean
    radiance error (%, worst channel) of an extracted light against a true one."""
    tx, ty = np.asarray(truth["x_axis"]), np.asarray(truth["y_axis"])
    if abs(light.x_axis @ tx) >= abs(light.x_axis @ ty):
        w_err, h_err = light.width - truth["width"], light.height - truth["height"]
    else:
        w_err, h_err = light.height - truth["width"], light.width - truth["height"]
    cos = float(np.clip(light.normal @ np.asarray(truth["normal"]), -1.0, 1.0))
    rad = 100.0 * (light.radiance / np.asarray(truth["radiance"]) - 1.0)
    return {"centre_m": float(np.linalg.norm(light.centre - np.asarray(truth["centre"]))),
            "width_m": float(w_err), "height_m": float(h_err), "normal_deg": math.degrees(math.acos(cos)),
            "radiance_pct": float(np.max(np.abs(rad)))}


def _match(extraction, truths):
    """Every true light has exactly one extracted light within 0.3 m; nothing else is extracted."""
    found = {}
    for t in truths:
        near = [x for x in extraction.lights if np.linalg.norm(x.centre - np.asarray(t["centre"])) < 0.3]
        assert len(near) == 1, f"true light {t['name']}: {len(near)} extracted lights nearby"
        found[t["name"]] = near[0]
    assert len(extraction.lights) == len(truths), [x.describe() for x in extraction.lights]
    return found


TOL = {"clean": {"centre_m": 0.01, "size_m": 0.015, "normal_deg": 2.0, "radiance_pct": 0.5},
       "noisy": {"centre_m": 0.02, "size_m": 0.03, "normal_deg": 3.0, "radiance_pct": 1.0}}


@pytest.mark.parametrize("case", ["clean", "noisy"])
def test_room_lights_match_truth(case, request):
    cap, samples, volume, ex = request.getfixturevalue(case)
    truths = _truth(cap)
    found = _match(ex, truths)
    tol = TOL[case]
    report = {}
    for t in truths:
        light = found[t["name"]]
        e = light_errors(light, t)
        report[t["name"]] = {k: round(v, 5) for k, v in e.items()}
        assert light.shape == "rect"
        assert e["centre_m"] <= tol["centre_m"], (t["name"], e)
        assert abs(e["width_m"]) <= tol["size_m"] and abs(e["height_m"]) <= tol["size_m"], (t["name"], e)
        assert e["normal_deg"] <= tol["normal_deg"], (t["name"], e)
        assert e["radiance_pct"] <= tol["radiance_pct"], (t["name"], e)
        # why it exists: a bright seed, a threshold, PCA eigenvalues, rays and a good fit
        assert light.threshold >= ex.threshold > 0
        assert np.all(np.diff(light.eigenvalues) <= 0) and light.eigenvalues[-1] > 0
        assert light.sample_count > 1000 and light.fit_residual < 0.1
        # the rect explains its rays best (a ball centred by triangulation explains a panel about as
        # badly as a disk does: 0.28 against 0.33 for the strip, so their order is not asserted)
        assert light.residuals["rect"] < 0.1 < min(light.residuals["disk"], light.residuals["sphere"])
        assert "border" not in light.flags and "window-limited" not in light.flags
        assert light.texture.dtype == np.float32 and np.all(np.isfinite(light.texture))
        assert light.texture.shape[0] >= 8 and light.texture.shape[1] >= 8
    print(f"\n{case}: {json.dumps(report)}")
    # the key light carries most of the captured energy, the strip about a quarter; the rest is
    # walls and window (no spurious light above the energy threshold: _match checked the count)
    key, strip = found["key"].energy_share, found["strip"].energy_share
    assert 0.6 < key < 0.75 and 0.2 < strip < 0.28 and key + strip < 1.0
    assert not [s for s in ex.skipped if s.energy_share is not None and s.energy_share >= 0.01
                and "merged" not in s.reason]


def test_room_is_deterministic(clean):
    cap, samples, volume, ex = clean
    again = extract_lights(volume, samples)
    assert [x.as_dict() for x in again.lights] == [x.as_dict() for x in ex.lights]


def test_room_energy_share_filter_and_user_seeds(clean):
    cap, samples, volume, ex = clean
    only_key = extract_lights(volume, samples, LightSettings(min_energy_share=0.5))
    assert len(only_key.lights) == 1 and np.linalg.norm(only_key.lights[0].centre - [-1.2, 2.998, -0.6]) < 0.01
    assert any("below min_energy_share 0.5" in s.reason for s in only_key.skipped)
    # a user seed near the strip finds only the strip; one in the empty middle of the room is skipped
    seeded = extract_lights(volume, samples, LightSettings(seeds=((1.0, 2.9, 0.9), (0.0, 1.2, 0.0))))
    assert len(seeded.lights) == 1
    assert np.linalg.norm(seeded.lights[0].centre - [1.02, 2.998, 0.9]) < 0.01
    # skipped either as no light (no shape explains its rays) or, once a shape is fitted to its few
    # rays, as rays that converge nowhere in the room (since the ninth session's axis-plane candidates)
    assert len(seeded.skipped) == 1 and any(w in seeded.skipped[0].reason
                                            for w in ("no shape explains", "do not converge in the room"))
    # restricted shapes: the best disk is a much worse fit than the rectangle was
    disks = extract_lights(volume, samples, LightSettings(shapes=("disk",)))
    assert {x.shape for x in disks.lights} == {"disk"}
    assert min(x.fit_residual for x in disks.lights) > 5 * max(x.fit_residual for x in ex.lights)


# ---------------------------------------------------------------------------------------------
# a textured light from synthetic rays: what a renderer reads back is what was measured
def _rect_frame(yaw_deg: float):
    a = math.radians(yaw_deg)
    x = np.array([math.cos(a), 0.0, -math.sin(a)])
    normal = np.array([0.0, -1.0, 0.0])
    y = np.cross(-normal, x)
    return x, y, normal


CENTRE = np.array([0.3, 3.0, -0.2])
SIZE = (0.8, 0.5)


def _texture_truth(lx: np.ndarray, ly: np.ndarray) -> np.ndarray:
    """Asymmetric in both axes: 1000 nits where local x > 0.1 m and y > 0.05 m, 700 elsewhere."""
    hot = (lx > 0.1) & (ly > 0.05)
    return np.where(hot[:, None], [[1000.0, 950.0, 900.0]], [[700.0, 700.0, 700.0]])


def _synthetic_rays(width: int = 192):
    from usdibl.probe.latlong import latlong_directions
    from usdibl.spatial.radiance_samples import RadianceSamples

    x_ax, y_ax, normal = _rect_frame(25.0)
    axes = [np.linspace(-0.75, 0.75, 3)] * 3
    probes = np.array([[x, 1.5 + y, z] for z in axes[2] for y in axes[1] for x in axes[0]])
    d = latlong_directions(width, width // 2, np.float64).reshape(-1, 3)
    o = np.repeat(probes, d.shape[0], axis=0)
    d = np.tile(d, (len(probes), 1))
    rgb = np.ones((len(o), 3))
    t = (CENTRE[1] - o[:, 1]) / np.where(np.abs(d[:, 1]) > 1e-9, d[:, 1], np.nan)
    hit = o + t[:, None] * d
    lx, ly = (hit - CENTRE) @ x_ax, (hit - CENTRE) @ y_ax
    on = (t > 0) & (np.abs(lx) <= SIZE[0] / 2) & (np.abs(ly) <= SIZE[1] / 2)
    rgb[on] = _texture_truth(lx[on], ly[on])
    sa = np.full(len(o), 4 * math.pi / (width * width // 2))
    samples = RadianceSamples(o, d.astype(np.float32), rgb.astype(np.float32), sa.astype(np.float32),
                              np.repeat(np.arange(len(probes)), width * width // 2).astype(np.int32))
    return samples, on, lx, ly


def test_textured_light_reads_back_where_it_was_measured(tmp_path):
    """Extract a light with an asymmetric texture, write its layer, render the capture's rays with
    the reference renderer (which reads only USD): the radiance lands where it was measured."""
    from usdibl.capture.frames import write_exr
    from dataclasses import replace

    from usdibl.usd.lights_layer import write_lights_layer
    from usdibl.usd.stage import Provenance
    from usdibl_hydra import radiance_along
    from usdibl_hydra.scene import clear_scene_cache

    samples, on, lx, ly = _synthetic_rays()
    grid = GridSpec.from_bounds((-2.5, 0.0, -2.5), (2.5, 4.0, 2.5), 0.05)
    volume = build_focal_volume(samples.origins, samples.dirs, samples.radiance, grid, threads=2)
    ex = extract_lights(volume, samples, LightSettings(threshold=100.0))
    assert len(ex.lights) == 1
    light = ex.lights[0]
    x_ax, y_ax, normal = _rect_frame(25.0)
    assert light.shape == "rect"
    assert np.linalg.norm(light.centre - CENTRE) < 0.01
    assert light.normal @ normal > math.cos(math.radians(1.0))
    assert abs(abs(light.x_axis @ x_ax) - 1) < 1e-3       # width along the true long side
    assert abs(light.width - SIZE[0]) < 0.015 and abs(light.height - SIZE[1]) < 0.015

    def rendered_error(texture: np.ndarray, name: str) -> np.ndarray:
        """Relative luminance error of the rendered radiance along the measured rays."""
        write_exr(tmp_path / name / "lights" / "Light_1.exr", texture)
        layer = write_lights_layer(tmp_path / name / "lights.usda", [replace(light, texture_file="./lights/Light_1.exr")],
            Provenance("test textured light"))
        clear_scene_cache()
        rendered = radiance_along(layer, samples.origins[idx], samples.dirs[idx].astype(np.float64), spp=1,
                                  max_depth=1, threads=2)
        return np.abs(rendered @ LUM / (samples.radiance[idx].astype(np.float64) @ LUM) - 1.0)

    # rays that hit the true light at least 4 cm + a texel from its edges and from the texture's step
    texel = max(light.width / light.texture.shape[1], light.height / light.texture.shape[0])
    m = 0.04 + texel
    inner = on & (np.abs(lx) < SIZE[0] / 2 - m) & (np.abs(ly) < SIZE[1] / 2 - m)
    inner &= (np.abs(lx - 0.1) > m) | (ly < 0.05 - m)
    inner &= (np.abs(ly - 0.05) > m) | (lx < 0.1 - m)
    idx = np.flatnonzero(inner)[::3]
    assert idx.size > 1000, idx.size
    rel = rendered_error(light.texture, "as_written")
    assert np.percentile(rel, 99) < 0.01, np.percentile(rel, [50, 90, 99, 100])
    # the test can tell: a texture mirrored in either axis puts 1000 nits where 700 were measured
    for name, tex in (("mirror_x", light.texture[:, ::-1]), ("mirror_y", light.texture[::-1])):
        wrong = rendered_error(np.ascontiguousarray(tex), name)
        assert np.mean(wrong > 0.2) > 0.15, (name, np.mean(wrong > 0.2))


# ---------------------------------------------------------------------------------------------
# synthetic volumes: degenerate regions, each with an exact outcome (volume only, no samples)
H = 0.05
DIMS = (24, 16, 24)


def synthetic_volume(lights, dims=DIMS, h=H, background=0.5) -> FocalVolume:
    """Every voxel present (50 rays, zero variance: photo-consistent); ``lights`` maps cells to RGB."""
    g = GridSpec((0.0, 0.0, 0.0), h, dims)
    ijk = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3).astype(np.int32)
    mean = np.full((len(ijk), 3), background, np.float32)
    for cells, rgb in lights:
        mean[g.flat_keys(np.asarray(cells))] = rgb
    n = len(ijk)
    return FocalVolume(g, ijk, np.full(n, 50, np.uint64), mean, np.zeros(n, np.float32), np.zeros(n, np.float32), {})


def box(i0, i1, j0, j1, k0, k1):
    return [(i, j, k) for i in range(i0, i1) for j in range(j0, j1) for k in range(k0, k1)]


def centre_of(i0, i1, j0, j1, k0, k1):
    return np.array([(i0 + i1) / 2, (j0 + j1) / 2, (k0 + k1) / 2]) * H


SETTINGS = LightSettings(threshold=100.0)


def test_single_voxel_is_a_point_like_sphere():
    ex = extract_lights(synthetic_volume([(box(10, 11, 8, 9, 10, 11), (1000, 1000, 1000))]), None, SETTINGS)
    assert len(ex.lights) == 1 and not ex.skipped
    light = ex.lights[0]
    assert light.shape == "sphere" and {"point-like", "volume-only"} <= set(light.flags)
    np.testing.assert_allclose(light.centre, centre_of(10, 11, 8, 9, 10, 11), atol=1e-9)
    assert light.radius == pytest.approx((3 / (4 * math.pi)) ** (1 / 3) * H)     # the voxel's volume
    np.testing.assert_allclose(light.radiance, 1000.0)
    np.testing.assert_allclose(light.eigenvalues, [H * H / 12] * 3)              # no zero eigenvalue
    assert light.sample_count == 0 and light.energy_share == 1.0


def test_line_is_skipped_with_a_reason():
    ex = extract_lights(synthetic_volume([(box(5, 15, 8, 9, 10, 11), (1000, 1000, 1000))]), None, SETTINGS)
    assert ex.lights == ()
    assert len(ex.skipped) == 1 and "line-like" in ex.skipped[0].reason and ex.skipped[0].region_voxels == 10


def test_plane_is_a_rect_of_its_size():
    cells = box(5, 13, 8, 9, 6, 12)                     # 8 x 1 x 6 voxels
    ex = extract_lights(synthetic_volume([(cells, (1000, 900, 800))]), None, SETTINGS)
    assert len(ex.lights) == 1
    light = ex.lights[0]
    assert light.shape == "rect"
    np.testing.assert_allclose(light.centre, centre_of(5, 13, 8, 9, 6, 12), atol=H / 8)
    assert abs(abs(light.normal[1]) - 1) < 1e-6
    assert light.width == pytest.approx(8 * H, abs=H / 8) and light.height == pytest.approx(6 * H, abs=H / 8)
    assert abs(light.x_axis[0]) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(light.radiance, [1000, 900, 800], rtol=1e-5)
    assert light.texture.shape == (6, 8, 3)
    assert light.residuals["rect"] < 0.02 < light.residuals["disk"]
    assert light.flags == ("volume-only",)


def test_two_touching_lights_of_different_radiance_are_two_lights():
    a, b = box(4, 10, 8, 9, 6, 12), box(10, 16, 8, 9, 6, 12)
    ex = extract_lights(synthetic_volume([(a, (1000, 1000, 1000)), (b, (400, 400, 400))]), None, SETTINGS)
    assert len(ex.lights) == 2
    bright, dim = ex.lights                             # by energy share
    np.testing.assert_allclose(bright.centre, centre_of(4, 10, 8, 9, 6, 12), atol=H / 8)
    np.testing.assert_allclose(dim.centre, centre_of(10, 16, 8, 9, 6, 12), atol=H / 8)
    for x, level in ((bright, 1000.0), (dim, 400.0)):
        assert x.shape == "rect"
        assert x.width == pytest.approx(6 * H, abs=H / 8) and x.height == pytest.approx(6 * H, abs=H / 8)
        np.testing.assert_allclose(x.radiance, level, rtol=1e-5)
    assert bright.energy_share == pytest.approx(1000 / 1400, rel=1e-3)


def test_two_touching_lights_of_equal_radiance_are_one():
    a, b = box(4, 10, 8, 9, 6, 12), box(10, 16, 8, 9, 6, 12)
    ex = extract_lights(synthetic_volume([(a + b, (1000, 1000, 1000))]), None, SETTINGS)
    assert len(ex.lights) == 1
    x = ex.lights[0]
    assert x.width == pytest.approx(12 * H, abs=H / 8) and x.height == pytest.approx(6 * H, abs=H / 8)


@pytest.mark.parametrize("cells, expect", [
    (box(5, 13, 15, 16, 6, 12), (8, 6)),                # the grid's top voxel layer
    (box(0, 8, 8, 9, 6, 12), (8, 6)),                   # against the x = 0 face
])
def test_light_at_the_grid_border_is_fitted_and_flagged(cells, expect):
    ex = extract_lights(synthetic_volume([(cells, (1000, 1000, 1000))]), None, SETTINGS)
    assert len(ex.lights) == 1
    x = ex.lights[0]
    assert x.shape == "rect" and "border" in x.flags
    assert x.width == pytest.approx(expect[0] * H, abs=H / 8) and x.height == pytest.approx(expect[1] * H, abs=H / 8)


def test_disk_and_ball_choose_disk_and_sphere():
    disk = [(i, 8, k) for i in range(24) for k in range(24) if (i - 12) ** 2 + (k - 12) ** 2 <= 36]
    ex = extract_lights(synthetic_volume([(disk, (1000, 1000, 1000))]), None, SETTINGS)
    assert len(ex.lights) == 1 and ex.lights[0].shape == "disk"
    assert ex.lights[0].radius == pytest.approx(math.sqrt(len(disk) / math.pi) * H, rel=0.03)
    ball = [(i, j, k) for i in range(24) for j in range(16) for k in range(24)
            if (i - 12) ** 2 + (j - 8) ** 2 + (k - 12) ** 2 <= 9]
    ex = extract_lights(synthetic_volume([(ball, (1000, 1000, 1000))]), None, SETTINGS)
    assert len(ex.lights) == 1 and ex.lights[0].shape == "sphere"
    np.testing.assert_allclose(ex.lights[0].centre, np.array([12.5, 8.5, 12.5]) * H, atol=1e-9)
    assert ex.lights[0].radius == pytest.approx((3 * len(ball) / (4 * math.pi)) ** (1 / 3) * H, rel=1e-9)


def test_nothing_bright_and_empty_volume():
    ex = extract_lights(synthetic_volume([]), None, SETTINGS)
    assert ex.lights == () and ex.skipped == () and ex.stats["seeds"] == 0
    g = GridSpec((0.0, 0.0, 0.0), H, (4, 4, 4))
    empty = FocalVolume(g, np.zeros((0, 3), np.int32), np.zeros(0, np.uint64), np.zeros((0, 3), np.float32),
                        np.zeros(0, np.float32), np.zeros(0, np.float32), {})
    assert extract_lights(empty).lights == ()


def test_relative_threshold_and_min_energy_share_in_volume_mode():
    vol = synthetic_volume([(box(4, 10, 8, 9, 6, 12), (1000, 1000, 1000)),
                            (box(16, 17, 8, 9, 16, 17), (300, 300, 300))])
    assert luminance_threshold(vol, 100.0, 90.0) == pytest.approx(50.0, rel=1e-5)   # 100 x the background 0.5
    ex = extract_lights(vol, None, LightSettings(min_energy_share=0.01))
    assert len(ex.lights) == 1 and ex.lights[0].shape == "rect"
    assert len(ex.skipped) == 1 and "below min_energy_share" in ex.skipped[0].reason


def test_region_pca_is_voxel_aware():
    c, ev, axes = region_pca([[0, 0, 0]], [1.0], 0.1)
    np.testing.assert_allclose(ev, [0.01 / 12] * 3)
    line = np.stack([np.arange(10) * 0.1, np.zeros(10), np.zeros(10)], axis=1)
    c, ev, axes = region_pca(line, np.ones(10), 0.1)
    np.testing.assert_allclose(ev, [(100 * 0.01) / 12, 0.01 / 12, 0.01 / 12])    # n^2 h^2 / 12 along the line
    np.testing.assert_allclose(np.abs(axes[0]), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(c, [0.45, 0, 0])


def test_texel_orientation_follows_usdlux():
    # first pixel of the top row at local (+X, +Y), last pixel of the bottom row at (-X, -Y)
    x, y = texel_to_light_local(0, 0, 4, 8, 2.0, 1.0)
    assert x > 0 and y > 0 and x == pytest.approx(0.875) and y == pytest.approx(0.375)
    x, y = texel_to_light_local(3, 7, 4, 8, 2.0, 1.0)
    assert x == pytest.approx(-0.875) and y == pytest.approx(-0.375)


def test_settings_are_validated():
    with pytest.raises(VolumeError, match="min_energy_share"):
        LightSettings(min_energy_share=1.5)
    with pytest.raises(VolumeError, match="shapes"):
        LightSettings(shapes=("cube",))
    with pytest.raises(VolumeError, match="seeds"):
        LightSettings(seeds=((1.0, 2.0),))
    with pytest.raises(VolumeError, match="region_relative"):
        LightSettings(region_relative=1.0)
    with pytest.raises(VolumeError, match="FocalVolume"):
        extract_lights("not a volume")  # type: ignore[arg-type]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 9), st.integers(0, 7), st.integers(0, 9), st.integers(1, 5),
                          st.integers(1, 4), st.integers(1, 5), st.floats(200.0, 2000.0)), min_size=1, max_size=3))
def test_random_boxes_never_crash_and_every_light_is_writable(boxes):
    """Any union of boxes (single voxels, lines, slabs, blocks, touching or overlapping, at the
    border): a clear outcome for every region, and every light is valid for the USD writer."""
    from dataclasses import replace

    from usdibl.usd.lights_layer import define_extracted_light
    from usdibl.usd.stage import Provenance, new_stage

    dims = (10, 8, 10)
    lights = [(box(i, min(i + a, dims[0]), j, min(j + b, dims[1]), k, min(k + c, dims[2])), (v, v, v))
              for i, j, k, a, b, c, v in boxes]
    ex = extract_lights(synthetic_volume(lights, dims=dims), None, SETTINGS)
    assert len(ex.lights) + len(ex.skipped) >= 1
    assert all(s.reason for s in ex.skipped)
    stage = new_stage(default_prim="World", provenance=Provenance("t"))
    for n, x in enumerate(ex.lights, start=1):
        assert x.shape in ("rect", "disk", "sphere")
        assert np.isfinite(x.centre).all() and abs(np.linalg.norm(x.normal) - 1) < 1e-9
        assert x.width > 0 and x.height > 0 and x.radius > 0 and np.isfinite(x.radiance).all()
        assert 0 <= x.fit_residual < SETTINGS.max_residual and 0 < x.energy_share <= 1
        r = x.world_from_light[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) > 0
        define_extracted_light(stage, f"/World/Light_{n}", replace(x, texture_file="./t.exr"))
