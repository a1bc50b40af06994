"""Radiance samples (x_l, w_l, L_l): counts, directions, origins, solid angles, percentile selection.

Small hand-made captures (a few EXRs and a manifest) so every expected value is known exactly.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdibl.capture.frames import write_exr
from usdibl.capture.manifest import load_capture
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.spatial.radiance_samples import concatenate_samples, radiance_samples

W_LL, H_LL = 64, 32
N_BALL, R_BALL = 48, 22.0
LUM = np.array([0.2126, 0.7152, 0.0722])


def _pose(rot: np.ndarray, pos) -> list[list[float]]:
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = pos
    return m.tolist()


def _image(h: int, w: int, seed: int) -> np.ndarray:
    """Distinct, positive values (a ramp plus a per-frame offset), so percentiles are exact."""
    rng = np.random.default_rng(seed)
    base = np.arange(h * w, dtype=np.float64).reshape(h, w) / (h * w) + 0.01
    return np.stack([base * 3.0, base * 2.0 + 0.001 * rng.random((h, w)), base], axis=-1).astype(np.float32)


POSES = [(np.eye(3), (0.0, 1.5, 0.0)),
         (Rotation.from_euler("y", 90, degrees=True).as_matrix(), (0.5, 1.0, -0.25)),
         (Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix(), (-0.3, 2.0, 0.4))]


def _capture(tmp_path, projection: str, **ball):
    h, w = (H_LL, W_LL) if projection == "latlong" else (N_BALL, N_BALL)
    images = []
    for i in range(len(POSES)):
        rel = f"probe/p.{1001 + i:04d}.exr"
        write_exr(tmp_path / rel, _image(h, w, i))
        images.append(rel)
    probe = {"projection": projection, "images": "probe/p.####.exr", "frames": [1001, 1000 + len(POSES)],
             "poses": [{"frame": 1001 + i, "world_from_probe": _pose(r, p)} for i, (r, p) in enumerate(POSES)]}
    if projection == "mirrorball":
        probe["mirrorball"] = {"center_px": [N_BALL / 2, N_BALL / 2], "radius_px": R_BALL, "distance_over_radius": None,
                               "reflectance": [0.5, 0.6, 0.8], **ball}
    manifest = {"usdibl_capture": 1, "name": "t", "up_axis": "Y", "meters_per_unit": 1.0,
                "color_space": "lin_rec709_scene", "fps": 25.0, "probe": probe}
    (tmp_path / "capture.json").write_text(json.dumps(manifest))
    return load_capture(tmp_path / "capture.json")


@pytest.fixture(scope="module")
def latlong(tmp_path_factory):
    return _capture(tmp_path_factory.mktemp("ll"), "latlong")


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    return _capture(tmp_path_factory.mktemp("mb"), "mirrorball", radius_m=0.05)


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_latlong_counts_directions_origins_radiance(latlong, stride):
    s = radiance_samples(latlong, stride=stride)
    rows = np.arange(stride // 2, H_LL, stride)
    cols = np.arange(stride // 2, W_LL, stride)
    per_frame = rows.size * cols.size
    assert len(s) == per_frame * len(POSES)                     # pixels x frames
    assert s.origins.dtype == np.float64 and s.dirs.dtype == np.float32 and s.radiance.dtype == np.float32
    np.testing.assert_array_equal(np.bincount(s.frame), [per_frame] * len(POSES))
    np.testing.assert_allclose(np.linalg.norm(s.dirs, axis=1), 1.0, atol=1e-6)
    local = latlong_directions(W_LL, H_LL, np.float64)[np.ix_(rows, cols)].reshape(-1, 3)
    for i, (rot, pos) in enumerate(POSES):
        sel = s.frame == i
        np.testing.assert_allclose(s.dirs[sel], local @ rot.T, atol=1e-6)   # world = R @ probe
        np.testing.assert_array_equal(s.origins[sel], np.broadcast_to(pos, (per_frame, 3)))
        img = _image(H_LL, W_LL, i)[np.ix_(rows, cols)].reshape(-1, 3)
        np.testing.assert_array_equal(s.radiance[sel], img)


def test_latlong_solid_angles_sum_to_4pi(latlong):
    s1 = radiance_samples(latlong, stride=1)
    for i in range(len(POSES)):
        assert float(s1.solid_angle[s1.frame == i].astype(np.float64).sum()) == pytest.approx(4 * math.pi, rel=1e-6)
    exact = latlong_solid_angles(W_LL, H_LL)
    np.testing.assert_allclose(s1.solid_angle[s1.frame == 0].reshape(H_LL, W_LL),
                               np.broadcast_to(exact, (H_LL, W_LL)), rtol=1e-6)
    # stride 2: each sample stands for a 2 x 2 block (solid angle x 4): the sum is 4 pi to O(1 / H^2)
    s2 = radiance_samples(latlong, stride=2)
    for i in range(len(POSES)):
        assert float(s2.solid_angle[s2.frame == i].astype(np.float64).sum()) == pytest.approx(4 * math.pi, rel=2e-3)


@pytest.mark.parametrize("q", [50.0, 90.0, 99.0])
def test_percentile_keeps_the_right_share(latlong, q):
    full = radiance_samples(latlong)
    s = radiance_samples(latlong, min_luminance_percentile=q)
    n = H_LL * W_LL
    for i in range(len(POSES)):
        kept = s.radiance[s.frame == i].astype(np.float64) @ LUM
        allv = full.radiance[full.frame == i].astype(np.float64) @ LUM
        share = kept.size / n
        assert 1 - q / 100 <= share <= 1 - q / 100 + 1.0 / n + 1e-12
        dropped = np.setdiff1d(allv, kept)
        assert kept.min() > dropped.max()        # exactly the brightest ones


def test_mirrorball_origins_on_ball_and_reflection(ball):
    s = radiance_samples(ball)
    r_m = 0.05
    assert len(s) > 0 and set(np.unique(s.frame)) == set(range(len(POSES)))
    np.testing.assert_allclose(np.linalg.norm(s.dirs, axis=1), 1.0, atol=1e-6)
    for i, (rot, pos) in enumerate(POSES):
        sel = s.frame == i
        rel = s.origins[sel] - np.asarray(pos)
        np.testing.assert_allclose(np.linalg.norm(rel, axis=1), r_m, rtol=1e-6)    # on the ball
        n_probe = (rel / r_m) @ rot                     # normal in the probe frame
        v = np.array([0.0, 0.0, -1.0])                  # the camera looks along the probe's -Z
        w_probe = v - 2.0 * (n_probe @ v)[:, None] * n_probe
        np.testing.assert_allclose(s.dirs[sel], w_probe @ rot.T, atol=2e-6)
        # the rim band beyond 160 degrees from the camera axis (+Z) is not trusted
        assert np.all(w_probe[:, 2] >= math.cos(math.radians(160.0)) - 1e-6)
        # the orthographic map is equal-area: 4 sr per unit disc area, (1 / R)^2 per pixel
        np.testing.assert_allclose(s.solid_angle[sel], 4.0 / R_BALL ** 2, rtol=1e-6)


def test_mirrorball_radiance_divided_by_reflectance_and_counts(ball):
    s = radiance_samples(ball)
    img = _image(N_BALL, N_BALL, 0)
    cc, rr = np.meshgrid(np.arange(N_BALL), np.arange(N_BALL))
    x = (cc + 0.5 - N_BALL / 2) / R_BALL
    y = (N_BALL / 2 - (rr + 0.5)) / R_BALL
    r2 = x * x + y * y
    lim = 1.0 - 1.5 / R_BALL
    polar_ok = (1.0 - 2.0 * r2) >= math.cos(math.radians(160.0))   # w_z = 1 - 2 r^2 (orthographic)
    keep = (r2 <= lim * lim) & polar_ok
    sel = s.frame == 0
    assert np.count_nonzero(sel) == np.count_nonzero(keep)
    np.testing.assert_allclose(s.radiance[sel], img[keep] / np.array([0.5, 0.6, 0.8], np.float32), rtol=1e-6)
    # the kept disc r <= r_max (the tighter of the 1.5 px margin and the 160 degree band, r = sin 80 deg)
    # covers 4 pi r_max^2 of the sphere (equal-area map), up to the pixelation of its edge
    r_max = min(lim, math.sin(math.radians(80.0)))
    assert float(s.solid_angle[sel].astype(np.float64).sum()) == pytest.approx(4 * math.pi * r_max ** 2, rel=0.03)


def test_mirrorball_footprint_is_the_pixels_radial_length(ball, latlong):
    """Each ball sample carries its pixel's long side: 2 / (R sqrt(1 - r^2)) radians at disc radius r,
    i.e. sqrt(solid angle) / cos(theta / 2) at polar angle theta from the camera axis (1 at the
    centre, 3.9 at 150 degrees); the halo test's footprint solid angle is its square. A lat-long
    sample's footprint is sqrt(solid angle) and its footprint solid angle its solid angle."""
    s = radiance_samples(ball, frames=[1])
    rot, _ = POSES[1]
    w_probe = s.dirs.astype(np.float64) @ rot                  # directions in the probe frame
    cos_half = np.sqrt((1.0 + w_probe[:, 2]) / 2.0)           # cos(theta / 2), theta from +Z
    np.testing.assert_allclose(s.footprint, np.sqrt(s.solid_angle) / cos_half, rtol=1e-4)
    np.testing.assert_allclose(s.footprint_solid_angle, s.solid_angle / cos_half ** 2, rtol=2e-4)
    assert s.footprint.max() / math.sqrt(4.0 / R_BALL ** 2) > 2.5   # to 137 deg: the 1.5 px inset of a 22 px ball
    both = concatenate_samples([s, radiance_samples(latlong, frames=[0])])
    ll = both.frame == 0
    np.testing.assert_allclose(both.footprint_solid_angle[ll], both.solid_angle[ll], rtol=1e-6)
    assert both.footprint.shape == (len(both),)


def test_mirrorball_without_radius_has_origins_at_the_centre(tmp_path):
    cap = _capture(tmp_path, "mirrorball")
    s = radiance_samples(cap, stride=2)
    for i, (_, pos) in enumerate(POSES):
        np.testing.assert_allclose(s.origins[s.frame == i], np.broadcast_to(pos, (np.count_nonzero(s.frame == i), 3)))


def test_bad_arguments(latlong):
    with pytest.raises(ValueError, match="stride"):
        radiance_samples(latlong, stride=0)
    with pytest.raises(ValueError, match="percentile"):
        radiance_samples(latlong, min_luminance_percentile=101)
