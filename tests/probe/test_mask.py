"""Hold-out masks and the two-view merge, on rendered mirror balls of a real panorama with a
synthetic photographer (at each view's disc centre) and stand (below the ball) painted in."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.capture.manifest import MirrorBall
from usdibl.probe.fill import fill_holes
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.probe.mask import merge_two_views, merge_views
from usdibl.probe.mirrorball import mirrorball_to_world, pixel_to_disc
from usdibl.probe.resample import Unwarped, resample_latlong, unwarp_mirrorball
from usdibl_samples.environment import render_mirrorball, yaw_matrix

SIZE, WIDTH = 192, 128            # ball image (px) and lat-long width (texels)
PHOTOGRAPHER_DEG, STAND_DEG = 15.0, 12.0   # half-angles of the painted cones
MARGIN_DEG = 3.0                  # the mask covers 3 degrees more than what it hides
LUM = np.array([0.2126, 0.7152, 0.0722])
DOWN = np.array([0.0, -1.0, 0.0])


def _painted(truth: np.ndarray, world_from_probe: np.ndarray) -> np.ndarray:
    d = latlong_directions(truth.shape[1], dtype=np.float64)
    env = np.array(truth)
    env[d @ (world_from_probe[:3, :3] @ [0.0, 0.0, 1.0]) > np.cos(np.radians(PHOTOGRAPHER_DEG))] = (0.3, 0.25, 0.2)
    env[d @ DOWN > np.cos(np.radians(STAND_DEG))] = (1.0, 1.0, 1.0)
    return env


def _keep(world_from_probe: np.ndarray) -> np.ndarray:
    col, row = np.meshgrid(np.arange(SIZE), np.arange(SIZE))
    w = np.nan_to_num(mirrorball_to_world(*pixel_to_disc(col, row, (SIZE / 2, SIZE / 2), SIZE / 2)), nan=0.0)
    hidden = ((w[..., 2] > np.cos(np.radians(PHOTOGRAPHER_DEG + MARGIN_DEG)))
              | ((w @ world_from_probe[:3, :3].T) @ DOWN > np.cos(np.radians(STAND_DEG + MARGIN_DEG))))
    return (~hidden).astype(np.float32)


@pytest.fixture(scope="module")
def scene(courtyard_small):
    truth = np.array(courtyard_small)
    ball = MirrorBall((SIZE / 2, SIZE / 2), SIZE / 2)
    views = {}
    for name, yaw in (("a", 0.0), ("b", 90.0)):
        m = yaw_matrix(yaw)
        img = render_mirrorball(_painted(truth, m), SIZE, world_from_probe=m, supersample=2)
        r = m[:3, :3].T                                   # probe_from_world: the world lat-long is the target
        views[name] = (unwarp_mirrorball(img, ball, WIDTH, source_from_target=r, keep=_keep(m)),
                       unwarp_mirrorball(img, ball, WIDTH, source_from_target=r), r)
    clean = unwarp_mirrorball(render_mirrorball(truth, SIZE, supersample=2), ball, WIDTH)
    return resample_latlong(truth, WIDTH, supersample=2).image, views, clean


def _err(img, gt, region) -> float:
    """Solid-angle weighted mean |luminance error| over the region, relative to its mean luminance."""
    sa = np.broadcast_to(latlong_solid_angles(WIDTH), region.shape)
    return float((np.abs(img @ LUM - gt @ LUM) * sa)[region].sum() / ((gt @ LUM) * sa)[region].sum())


def test_two_view_merge_fills_the_photographer_from_the_second_view(scene):
    gt, views, clean = scene
    d = latlong_directions(WIDTH, dtype=np.float64)
    photographer = d @ [0.0, 0.0, 1.0] > np.cos(np.radians(PHOTOGRAPHER_DEG))   # view a's, in the world
    (a, a_raw, ra), (b, _, rb) = views["a"], views["b"]
    assert a.valid[photographer].max() == 0 and b.valid[photographer].min() > 0.99
    merged = merge_two_views(a, b, ra, rb)
    e_raw, e_merged, e_clean = (_err(x, gt, photographer) for x in (a_raw.image, merged.image, clean.image))
    # measured (192 px ball, 128 x 64 lat-long, courtyard): the photographer left in 0.83, merged 0.106;
    # a view without a photographer resolves its own centre to 0.150 (the merge sees it from 90 degrees)
    assert e_raw > 0.7 and e_merged < 0.13 and e_merged < 1.1 * e_clean, (e_raw, e_merged, e_clean)
    bias = abs(float((merged.image @ LUM)[photographer].mean() / (gt @ LUM)[photographer].mean()) - 1.0)
    assert bias < 0.01, bias


def test_the_stand_hidden_in_both_views_carries_no_radiance(scene):
    gt, views, _ = scene
    d = latlong_directions(WIDTH, dtype=np.float64)
    stand = d @ DOWN > np.cos(np.radians(STAND_DEG))
    (a, a_raw, ra), (b, _, rb) = views["a"], views["b"]
    merged = merge_two_views(a, b, ra, rb)
    assert merged.valid[stand].max() == 0
    e_raw, e_merged = _err(a_raw.image, gt, stand), _err(merged.image, gt, stand)
    # measured: the white stand left in 19.9 (the ground is ~0.05), filled from the ground around it 0.085
    assert e_raw > 15 and e_merged < 0.12, (e_raw, e_merged)
    assert np.isfinite(merged.image).all() and merged.image.min() >= 0


def test_keep_mask_removes_a_constant_world_stand_exactly():
    ball = MirrorBall((32.0, 32.0), 32.0)
    img = np.full((64, 64, 3), 2.0, np.float32)
    img[40:, 28:36] = 1e4                                   # a bright stand in the lower disc
    keep = np.ones((64, 64), np.float32)
    keep[38:, 26:38] = 0.0
    u = unwarp_mirrorball(img, ball, 64, keep=keep, divide_reflectance=False)
    raw = unwarp_mirrorball(img, ball, 64, divide_reflectance=False)
    assert raw.image.max() > 100                            # without the mask the stand leaks in
    assert np.abs(u.image - 2.0).max() < 1e-5               # with it, none of its radiance
    assert u.valid.min() == 0 and float(u.valid.sum()) < float(raw.valid.sum())


def test_fill_holes_is_exact_on_constants_and_bounded_by_the_measured():
    rng = np.random.default_rng(4)
    for seed in range(8):
        w = (rng.random((16, 32)) > rng.uniform(0.2, 0.95)).astype(np.float32)
        w[0, 0] = 1.0
        const = fill_holes(np.full((16, 32, 3), 3.5), w)
        assert np.abs(const - 3.5).max() < 1e-6, seed
        vals = rng.uniform(1.0, 2.0, (16, 32, 3))
        out = fill_holes(vals, w)
        known = w > 0
        assert np.array_equal(out[known], vals[known].astype(np.float32))
        assert out.min() >= vals[known].min() - 1e-6 and out.max() <= vals[known].max() + 1e-6
    assert np.all(fill_holes(np.ones((4, 8, 3)), np.zeros((4, 8))) == 0)


def test_merge_views_without_axes_is_the_valid_weighted_mean():
    a = Unwarped(np.full((4, 8, 3), 1.0, np.float32), np.full((4, 8), 1.0, np.float32))
    b = Unwarped(np.full((4, 8, 3), 4.0, np.float32), np.full((4, 8), 0.5, np.float32))
    assert np.allclose(merge_views([a, b]).image, 2.0)
    with pytest.raises(ValueError, match="at least one"):
        merge_views([])


def _write_png(path, grey: np.ndarray) -> None:
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(grey.shape[1], grey.shape[0], 1, oiio.UINT8))
    out.write_image(np.round(np.clip(grey, 0, 1) * 255).astype(np.uint8)[..., None])
    out.close()


def _two_view_capture(tmp_path, courtyard_small):
    """A one-frame capture of two balls 90 degrees apart, each with its photographer and stand
    painted in and masked (probe.mask, probe.second_view)."""
    import json

    from usdibl.capture.manifest import load_capture
    from usdibl.io.images import write_exr

    truth = np.array(courtyard_small)
    for name, yaw in (("a", 0.0), ("b", 90.0)):
        m = yaw_matrix(yaw)
        (tmp_path / name).mkdir()
        write_exr(tmp_path / name / "v.0001.exr", render_mirrorball(_painted(truth, m), SIZE, world_from_probe=m,
                                                                     supersample=2))
        _write_png(tmp_path / f"mask_{name}.png", 1.0 - _keep(m))
    ball = {"center_px": [SIZE / 2, SIZE / 2], "radius_px": SIZE / 2, "reflectance": [1, 1, 1]}
    probe = {"projection": "mirrorball", "images": "a/v.####.exr", "frames": [1, 1], "mirrorball": ball,
             "mask": "mask_a.png", "second_view": {"images": "b/v.####.exr", "mirrorball": ball, "mask": "mask_b.png",
                                                   "probe_from_view": yaw_matrix(90.0).tolist()}}
    (tmp_path / "capture.json").write_text(json.dumps({"usdibl_capture": 1, "fps": 25, "probe": probe}))
    return load_capture(tmp_path / "capture.json")


PHOTOGRAPHER = latlong_directions(WIDTH, dtype=np.float64) @ [0.0, 0.0, 1.0] > np.cos(np.radians(PHOTOGRAPHER_DEG))


def test_second_view_manifest_form_merges_like_the_library(tmp_path, courtyard_small, scene):
    """probe.second_view (images, mirrorball, probe_from_view, mask) through unwarp_frame gives
    the same merge as merge_two_views on the views unwarped by hand."""
    from usdibl.probe.views import unwarp_frame

    gt, views, _ = scene
    cap = _two_view_capture(tmp_path, courtyard_small)
    assert cap.probe.second_view.images[0] == (tmp_path / "b/v.0001.exr").resolve()
    got = unwarp_frame(cap, 0, WIDTH)                       # target: view a's probe frame = the world here
    want = merge_two_views(views["a"][0], views["b"][0], views["a"][2], views["b"][2])
    assert np.abs(got.image - want.image).max() < 1e-5 and np.array_equal(got.valid, want.valid)
    assert _err(got.image, gt, PHOTOGRAPHER) < 0.13


def test_the_temporal_stage_merges_the_second_view(tmp_path, courtyard_small, scene):
    """usdibl temporal on the two-view capture writes the merged texture (was: the first view
    alone, its photographer filled from the surroundings, 2.09 in that region)."""
    from usdibl.io.images import read_image
    from usdibl.probe.views import unwarp_frame
    from usdibl.temporal.pipeline import TemporalSettings
    from usdibl.temporal.run import run_temporal

    gt, _, _ = scene
    (tmp_path / "cap").mkdir()
    cap = _two_view_capture(tmp_path / "cap", courtyard_small)
    out = tmp_path / "out"
    run_temporal(cap, out, TemporalSettings(width=WIDTH, filter_kind="none", filter_width=1, sh_order=0))
    (tex,) = sorted((out / "textures").glob("*.exr"))
    img = read_image(tex, layout="radiance")
    want = unwarp_frame(cap, 0, WIDTH)
    measured = want.valid > 0
    assert np.abs(img - want.image)[measured].max() < 1e-4 * float(want.image.max())
    assert _err(img, gt, PHOTOGRAPHER) < 0.13


@pytest.mark.parametrize("second,field", [
    ({"images": "b/v.####.exr", "mirrorball": {"center_px": [1, 1], "radius_px": 0}, "probe_from_view": np.eye(4)},
     "probe.second_view.mirrorball.radius_px"),
    ({"images": ["b.exr"], "mirrorball": {"center_px": [1, 1], "radius_px": 1}, "probe_from_view": np.eye(4)},
     "probe.second_view.images"),
    ({"images": "b/v.####.exr", "mirrorball": {"center_px": [1, 1], "radius_px": 1}, "probe_from_view": np.ones((4, 4))},
     "probe.second_view.probe_from_view"),
    ({"images": "b/v.####.exr", "mirrorball": {"center_px": [1, 1], "radius_px": 1}}, "probe.second_view.probe_from_view"),
])
def test_second_view_errors_name_the_field(tmp_path, second, field):
    import json

    from usdibl.capture.manifest import load_capture
    from usdibl.errors import CaptureError

    second = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in second.items()}
    probe = {"projection": "mirrorball", "images": "a/v.####.exr", "frames": [1, 2],
             "mirrorball": {"center_px": [1, 1], "radius_px": 1}, "second_view": second}
    (tmp_path / "capture.json").write_text(json.dumps({"usdibl_capture": 1, "fps": 25, "probe": probe}))
    with pytest.raises(CaptureError, match=f"'{field}'"):
        load_capture(tmp_path / "capture.json")


def test_latlong_probe_keep_mask():
    src = np.full((32, 64, 3), 0.7, np.float32)
    src[20:, 10:20] = 50.0                                   # a stand in a lat-long probe
    keep = np.ones((32, 64), np.float32)
    keep[19:, 9:21] = 0.0
    u = resample_latlong(src, 32, keep=keep)
    assert np.abs(u.image - 0.7).max() < 1e-5
    hidden = float(1.0 - (u.valid * latlong_solid_angles(32)).sum() / (4 * np.pi))
    want = float(1.0 - (keep * latlong_solid_angles(64, 32)).sum() / (4 * np.pi))
    assert abs(hidden - want) < 0.01, (hidden, want)
