"""Mirror-ball detection against rendered balls at known sub-pixel centres and radii."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.capture.ball import check_ball, detect_ball
from usdibl.errors import FrameError

from usdibl.probe.mirrorball import mirrorball_to_world
from usdibl_samples.environment import lookup_latlong


def render_ball(pano: np.ndarray, shape: tuple[int, int], centre: tuple[float, float], radius: float, *,
                supersample: int = 4, wall: float = 0.08, stand: bool = True, noise: float = 0.0,
                seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32: an orthographic ball reflecting ``pano`` (pixel i covers [i, i+1)) in
    front of a dim textured wall, a dark stand (44 px wide) hiding the rim's bottom, and
    signal-dependent Gaussian noise of ``noise`` x sqrt(value)."""
    h, w = shape
    offs = (np.arange(supersample) + 0.5) / supersample
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    acc = np.zeros((h, w, 3))
    cov = np.zeros((h, w, 1))
    for oy in offs:
        for ox in offs:
            x = (cols + ox - centre[0]) / radius
            y = (centre[1] - (rows + oy)) / radius
            inside = x * x + y * y <= 1
            d = mirrorball_to_world(np.where(inside, x, 0.0), np.where(inside, y, 0.0), None)
            acc += np.where(inside[..., None], lookup_latlong(pano, d), 0.0)
            cov += inside[..., None]
    n = supersample * supersample
    bg = wall * (1 + 0.5 * np.sin(cols / 23.0) * np.cos(rows / 31.0))[..., None] * np.ones(3)
    img = acc / n + (1 - cov / n) * bg
    if stand:
        img[(np.abs(cols + 0.5 - centre[0]) < 22) & (rows + 0.5 > centre[1] + radius - 25)] = 0.01
    if noise:
        img = img + np.random.default_rng(seed).normal(0, noise, img.shape) * np.sqrt(np.maximum(img, 1e-3))
    return img.astype(np.float32)

CASES = [((131.37, 118.62), 97.3, (256, 256)), ((100.2, 90.7), 61.45, (192, 240))]


@pytest.mark.parametrize("centre, radius, shape", CASES)
def test_ball_centre_and_radius_to_sub_pixel_with_noise_and_a_stand(hdri, centre, radius, shape):
    img = render_ball(np.asarray(hdri("courtyard")), shape, centre, radius, noise=0.01, seed=3)
    fit = detect_ball(img)
    err = np.hypot(fit.center_px[0] - centre[0], fit.center_px[1] - centre[1])
    # measured: 0.17 / 0.23 px centre and 0.18 / 0.24 px radius (the reflection's own gradients
    # next to the rim bias each sector's edge by up to 0.4 px; a flat ball is within 0.02 px)
    assert err < 0.3, (fit.center_px, centre)
    assert abs(fit.radius_px - radius) < 0.3, (fit.radius_px, radius)
    assert 0.1 < fit.residual_px < 0.5
    # the stand hides about 7 % of the rim: those rays are outliers, the rest support the fit
    assert 0.8 < fit.coverage < 0.97
    assert fit.inliers > 0.8 * 720


def test_flat_ball_is_exact(hdri):
    img = render_ball(np.ones((64, 128, 3), np.float32), (256, 256), (131.37, 118.62), 97.3, stand=False)
    fit = detect_ball(img)
    assert abs(fit.center_px[0] - 131.37) < 0.03 and abs(fit.center_px[1] - 118.62) < 0.03
    assert abs(fit.radius_px - 97.3) < 0.05
    assert fit.residual_px < 0.2


def test_check_warns_with_numbers(hdri):
    img = render_ball(np.asarray(hdri("courtyard")), (192, 240), (100.2, 90.7), 61.45, noise=0.01)
    fit = detect_ball(img)
    good = check_ball(img, (100.2, 90.7), 61.45, fit=fit)
    assert good.ok, good.warnings
    bad = check_ball(img, (100.2, 90.7), 66.45, fit=fit)
    assert not bad.ok
    assert abs(bad.d_radius_px - 5.0) < 0.3
    assert any(w.startswith("radius 4.") or w.startswith("radius 5.") for w in bad.warnings), bad.warnings
    assert "larger than the fitted edge" in bad.warnings[0]
    moved = check_ball(img, (103.2, 86.7), 61.45, fit=fit)
    assert abs(moved.d_center_px[0] - 3.0) < 0.3 and abs(moved.d_center_px[1] + 4.0) < 0.3
    said = f"centre {np.hypot(*moved.d_center_px):.1f} px off the fitted one"
    assert [w for w in moved.warnings if w.startswith(said)], moved.warnings
    assert not any(w.startswith("radius") for w in moved.warnings)


def test_no_ball_in_a_flat_frame():
    with pytest.raises(FrameError):
        detect_ball(np.full((64, 64, 3), 0.5, np.float32))
