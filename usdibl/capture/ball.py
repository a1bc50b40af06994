"""Finding the mirror ball in a frame: centre and radius to sub-pixel, with the ball's own evidence.

:func:`detect_ball` works in three steps:

1. **Coarse**: the frame's luminance, tone-compressed (``log1p``) and reduced to at most
   :data:`COARSE_SIDE` pixels, gives Canny edges; a circular Hough transform over radii from
   :data:`MIN_RADIUS_FRACTION` to half the short side picks the best-supported circle.
2. **Edge points**: along :data:`RAYS` rays from that centre, the linear luminance is
   sampled (bilinear) every :data:`PROFILE_STEP_PX` within a band around the radius; on each
   ray a derivative peak (first pass: the steepest; second pass: the outermost one of at
   least :data:`PEAK_FRACTION` of the steepest), placed at the centroid of the derivative
   around it, is one silhouette edge point. Linear, not tone-mapped values: a pixel the rim
   crosses is the coverage-weighted mean of ball and background, so the centroid of the
   ramp's derivative is the edge itself, whatever the contrast.
3. **Robust fit**: RANSAC (scikit-image) of a circle to the edge points with an inlier
   distance of :data:`INLIER_PX`, then the geometric least-squares circle of the inliers
   (scipy ``least_squares`` on the point-to-circle distances). Points where the rim is
   hidden (a stand, a hand) or reflects the background's own brightness fall out as
   outliers. Steps 2-3 run twice, the second time in a narrower band around the first fit.

The result (:class:`BallFit`) carries the fit residual (RMS distance of the inliers to the
circle, px), the inlier count and the fraction of the rim's angles that support it.
:func:`check_ball` compares a manifest's ball with the fit and words each disagreement with
its size ("radius 5.0 px larger than the fitted edge").

Coordinates are the manifest's: pixel ``i`` covers ``[i, i + 1)``, so a pixel centre is at
``i + 0.5`` (:func:`usdibl.probe.mirrorball.pixel_to_disc`).

References
----------
.. [1] Fischler, M. A., Bolles, R. C. (1981). Random sample consensus. Comm. ACM 24(6).
.. [2] Chernov, N. (2010). Circular and linear regression: fitting circles and lines by
   least squares. CRC Press (geometric circle fit).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..errors import FrameError

__all__ = ["BallFit", "BallCheck", "detect_ball", "check_ball", "edge_points", "fit_circle", "luminance",
           "COARSE_SIDE", "MIN_RADIUS_FRACTION", "RAYS", "PROFILE_STEP_PX", "EDGE_SMOOTHING_PX", "INLIER_PX",
           "FIRST_BAND_PX", "SECOND_BAND_PX", "PEAK_FRACTION", "CENTROID_PX", "CENTRE_TOLERANCE_PX",
           "RADIUS_TOLERANCE_PX", "MIN_COVERAGE"]

log = logging.getLogger(__name__)

#: Longest side of the coarse (Hough) image (px): the coarse circle only has to land within
#: the first band (FIRST_BAND_PX, or two coarse pixels, at full size); 128 px keeps the Hough
#: accumulator at a few MB and the transform under a second.
COARSE_SIDE = 128
#: Smallest ball radius searched, as a fraction of the frame's short side: a ball filmed for
#: lighting fills most of the frame; 0.1 still finds one a fifth of the frame across.
MIN_RADIUS_FRACTION = 0.1
#: Rays (edge samples) around the rim: 2 per degree; more cost time and add little once the
#: fit averages hundreds of points.
RAYS = 720
#: Radial sampling step of the profiles (px): a quarter pixel, so the parabola through the
#: steepest sample and its neighbours spans one pixel.
PROFILE_STEP_PX = 0.25
#: Gaussian smoothing of the luminance before the profiles (px, sigma): 0, none. Measured on
#: rendered balls (tests/capture/test_ball.py), sigma 0.5 / 0.7 / 1.0 moved the fitted radius
#: outwards by 0.05 / 0.1 / 0.25 px (the reflection's own gradient beside the rim blurs into
#: the rim step); the centroid over CENTROID_PX and the fit over hundreds of points average
#: the pixel noise instead.
EDGE_SMOOTHING_PX = 0.0
#: Second pass: a ray's edge is its outermost derivative peak of at least this fraction of
#: its largest (0.3 measured best: 1.0 took the reflection's steepest step inside the rim,
#: up to 2 px in, on a third of the rays).
PEAK_FRACTION = 0.3
#: Half-width (px) of the window over which the derivative's centroid places the edge: the
#: rim ramp of a pixel-coverage edge spans one pixel each side.
CENTROID_PX = 1.0
#: RANSAC inlier distance (px): the sub-pixel edge points of a clean rim lie within 0.3 px;
#: 1 px keeps noisy ones and rejects edges of a stand or of reflected features.
INLIER_PX = 1.0
#: Half-width of the first search band around the coarse radius (px at full size, at least
#: this and two coarse pixels): the coarse circle is within a coarse pixel or two.
FIRST_BAND_PX = 6.0
#: Half-width of the second band around the first fit (px): the first fit is within a
#: fraction of a pixel; 3 px keeps the whole smoothed rim ramp inside the band.
SECOND_BAND_PX = 3.0
#: check_ball: centre and radius differences (px) beyond which the manifest is warned about:
#: half a pixel is below what a person clicking a circle gets right, and above the fit's
#: own error on a clean rim (about 0.1 px).
CENTRE_TOLERANCE_PX = 0.5
RADIUS_TOLERANCE_PX = 0.5
#: Fraction of the rim's rays that must be inliers for a fit to be trusted without a warning.
MIN_COVERAGE = 0.5
# RANSAC trials: with half the points inliers, 200 trials miss an all-inlier triple with
# probability (1 - 1/8)^200 < 1e-11
_RANSAC_TRIALS = 200


@dataclass(frozen=True)
class BallFit:
    """A mirror ball found in a frame (manifest coordinates, px)."""

    center_px: tuple[float, float]
    radius_px: float
    residual_px: float          # RMS distance of the inlier edge points to the circle
    inliers: int
    edge_points: int
    coverage: float             # fraction of the RAYS angles with an inlier edge point
    coarse: tuple[float, float, float] = (0.0, 0.0, 0.0)   # Hough centre x, y and radius
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict:
        return {"center_px": [round(self.center_px[0], 4), round(self.center_px[1], 4)],
                "radius_px": round(self.radius_px, 4), "residual_px": round(self.residual_px, 4),
                "inliers": self.inliers, "edge_points": self.edge_points, "coverage": round(self.coverage, 4),
                "warnings": list(self.warnings)}


@dataclass(frozen=True)
class BallCheck:
    """A manifest's ball against the one fitted in the image."""

    fit: BallFit
    center_px: tuple[float, float]
    radius_px: float
    d_center_px: tuple[float, float]     # manifest - fit
    d_radius_px: float                   # manifest - fit
    warnings: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.warnings

    def as_dict(self) -> dict:
        return {"manifest": {"center_px": list(self.center_px), "radius_px": self.radius_px},
                "fit": self.fit.as_dict(), "d_center_px": [round(v, 4) for v in self.d_center_px],
                "d_radius_px": round(self.d_radius_px, 4), "warnings": list(self.warnings)}


def luminance(image: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float64 luminance of an (H, W, 3) or (H, W) image; non-finite values become 0."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3:
        if weights is None:
            from .colour import luminance_weights
            weights = luminance_weights()
        img = img[..., :3] @ np.asarray(weights, dtype=np.float64)
    elif img.ndim != 2:
        raise FrameError(f"a ball is found in an (H, W) or (H, W, 3) image, got shape {img.shape}")
    return np.where(np.isfinite(img), img, 0.0)


def _coarse(lum: np.ndarray) -> tuple[float, float, float]:
    """Hough circle (x, y, r) in full-size pixel-index coordinates (pixel centre = index)."""
    from skimage.feature import canny
    from skimage.transform import hough_circle

    h, w = lum.shape
    f = max(1, int(np.ceil(max(h, w) / COARSE_SIDE)))
    hh, ww = h // f, w // f
    small = lum[:hh * f, :ww * f].reshape(hh, f, ww, f).mean(axis=(1, 3))
    pos = small[small > 0]
    scale = float(np.median(pos)) if pos.size else 1.0
    tone = np.log1p(np.maximum(small, 0.0) / max(scale, 1e-30))
    edges = canny(tone, sigma=1.5)
    if not edges.any():
        raise FrameError("no edges in the frame: cannot find a mirror ball (an empty or flat image?)")
    short = min(hh, ww)
    radii = np.arange(max(3, int(MIN_RADIUS_FRACTION * short)), int(np.ceil(0.5 * short * 1.05)) + 1)
    # (radii, hh, ww) raw vote counts: the silhouette is the longest circular edge, where
    # votes normalised by circumference would prefer a small complete ring of the reflection
    acc = hough_circle(edges, radii, normalize=False)
    k, cy, cx = np.unravel_index(int(np.argmax(acc)), acc.shape)
    # a coarse pixel j covers full-size indices j*f .. j*f+f-1: its centre is j*f + (f-1)/2
    return float(cx * f + (f - 1) / 2), float(cy * f + (f - 1) / 2), float(radii[k] * f)


def edge_points(lum: np.ndarray, centre: tuple[float, float], radius: float, band: float,
                rays: int = RAYS, peak_fraction: float = 1.0) -> np.ndarray:
    """(N, 2) sub-pixel edge points (x, y, pixel-index coordinates) along ``rays`` rays from
    ``centre`` within ``radius +- band``.

    On each ray's bilinear luminance profile, the edge is the outermost local maximum of
    ``|d/dr|`` that reaches ``peak_fraction`` of the ray's largest (1: the steepest step;
    :data:`PEAK_FRACTION`: the outermost strong step, so a steep gradient of the reflection
    just inside the rim does not win), placed at the centroid of the same-signed derivative
    within :data:`CENTROID_PX` of it. Rays with no peak inside the band, or leaving the frame,
    are dropped.
    """
    from scipy.ndimage import gaussian_filter, map_coordinates

    smooth = gaussian_filter(lum, EDGE_SMOOTHING_PX, mode="nearest") if EDGE_SMOOTHING_PX > 0 else lum
    t = np.arange(-band, band + PROFILE_STEP_PX / 2, PROFILE_STEP_PX)
    ang = np.arange(rays) * (2 * np.pi / rays)
    xs = centre[0] + np.cos(ang)[:, None] * (radius + t[None, :])
    ys = centre[1] + np.sin(ang)[:, None] * (radius + t[None, :])
    h, w = lum.shape
    inside = (xs.min(1) >= 0) & (xs.max(1) <= w - 1) & (ys.min(1) >= 0) & (ys.max(1) <= h - 1)
    prof = map_coordinates(smooth, [ys.ravel(), xs.ravel()], order=1, mode="nearest").reshape(xs.shape)
    sd = np.gradient(prof, PROFILE_STEP_PX, axis=1)
    d = np.abs(sd)
    peak = np.zeros_like(d, dtype=bool)
    peak[:, 1:-1] = (d[:, 1:-1] >= d[:, :-2]) & (d[:, 1:-1] > d[:, 2:])
    peak &= d >= peak_fraction * d.max(axis=1, keepdims=True)
    peak[d.max(axis=1) <= 0] = False
    n = d.shape[1]
    k = n - 1 - np.argmax(peak[:, ::-1], axis=1)
    ok = inside & peak.any(axis=1)
    i = np.nonzero(ok)[0]
    half = int(round(CENTROID_PX / PROFILE_STEP_PX))
    cols = np.clip(k[i, None] + np.arange(-half, half + 1)[None, :], 0, n - 1)
    sign = np.sign(sd[i, k[i]])[:, None]
    wts = np.maximum(sign * sd[i[:, None], cols], 0.0)
    r_edge = radius + (t[cols] * wts).sum(1) / np.maximum(wts.sum(1), 1e-300)
    return np.column_stack([centre[0] + np.cos(ang[i]) * r_edge, centre[1] + np.sin(ang[i]) * r_edge])


def fit_circle(points: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Robust circle through ``points`` (N, 2): ((x, y, r), inlier mask).

    RANSAC (scikit-image ``CircleModel``, inlier distance :data:`INLIER_PX`), then the
    geometric least-squares circle of the inliers.
    """
    from scipy.optimize import least_squares
    from skimage.measure import CircleModel, ransac

    if len(points) < 3:
        raise FrameError(f"only {len(points)} rim edge points: cannot fit a circle")
    model, inliers = ransac(points, CircleModel, min_samples=3, residual_threshold=INLIER_PX,
                            max_trials=_RANSAC_TRIALS, rng=np.random.default_rng(seed))
    if model is None or inliers is None or inliers.sum() < 3:
        raise FrameError("the rim edge points fit no circle (RANSAC found no consensus)")
    p = points[inliers]
    x0 = np.array([*np.ravel(model.center), float(model.radius)], dtype=np.float64)

    def dist(q: np.ndarray) -> np.ndarray:
        return np.hypot(p[:, 0] - q[0], p[:, 1] - q[1]) - q[2]

    sol = least_squares(dist, x0, method="lm")
    return sol.x, inliers


def _fit_pass(lum: np.ndarray, c: tuple[float, float], r: float, band: float, seed: int, peak_fraction: float):
    pts = edge_points(lum, c, r, band, peak_fraction=peak_fraction)
    params, inl = fit_circle(pts, seed)
    return params, inl, pts


def detect_ball(image: np.ndarray, *, seed: int = 0, weights: np.ndarray | None = None) -> BallFit:
    """The mirror ball of a frame: centre and radius to sub-pixel (see the module notes).

    Parameters
    ----------
    image : array (H, W, 3) or (H, W)
        Linear pixels.
    seed : int
        Seed of RANSAC's sampling (the result is deterministic for a seed).
    weights : array (3,), optional
        Luminance weights (default the working space's, :func:`usdibl.capture.colour.luminance_weights`).

    Raises
    ------
    FrameError
        No edges, no circle, or too few rim points.
    """
    lum = luminance(image, weights)
    cx, cy, r = _coarse(lum)
    f = max(1, int(np.ceil(max(lum.shape) / COARSE_SIDE)))
    params, _, _ = _fit_pass(lum, (cx, cy), r, max(FIRST_BAND_PX, 2.0 * f), seed, 1.0)
    params, inl, pts = _fit_pass(lum, (params[0], params[1]), params[2], SECOND_BAND_PX, seed, PEAK_FRACTION)
    p = pts[inl]
    res = np.hypot(p[:, 0] - params[0], p[:, 1] - params[1]) - params[2]
    coverage = float(inl.sum()) / RAYS
    warnings = []
    if coverage < MIN_COVERAGE:
        warnings.append(f"only {100 * coverage:.0f}% of the rim supports the fit (at least "
                        f"{100 * MIN_COVERAGE:.0f}% expected): check the circle in the overlay")
    fit = BallFit((float(params[0]) + 0.5, float(params[1]) + 0.5), float(params[2]),
                  float(np.sqrt(np.mean(res ** 2))), int(inl.sum()), int(len(pts)), coverage,
                  (cx + 0.5, cy + 0.5, r), tuple(warnings))
    log.info("mirror ball: centre (%.2f, %.2f) px, radius %.2f px, residual %.3f px, %d/%d rim points",
             fit.center_px[0], fit.center_px[1], fit.radius_px, fit.residual_px, fit.inliers, fit.edge_points)
    return fit


def check_ball(image: np.ndarray, center_px: tuple[float, float], radius_px: float, *,
               fit: BallFit | None = None, seed: int = 0) -> BallCheck:
    """Compare a manifest's ball with the image's; one warning per disagreement, with numbers."""
    fit = detect_ball(image, seed=seed) if fit is None else fit
    dx = float(center_px[0]) - fit.center_px[0]
    dy = float(center_px[1]) - fit.center_px[1]
    dr = float(radius_px) - fit.radius_px
    warnings = list(fit.warnings)
    if abs(dr) > RADIUS_TOLERANCE_PX:
        warnings.append(f"radius {abs(dr):.1f} px {'larger' if dr > 0 else 'smaller'} than the fitted edge "
                        f"(manifest {radius_px:g}, fit {fit.radius_px:.2f} +- {fit.residual_px:.2f} px)")
    if np.hypot(dx, dy) > CENTRE_TOLERANCE_PX:
        warnings.append(f"centre {np.hypot(dx, dy):.1f} px off the fitted one (manifest "
                        f"({center_px[0]:g}, {center_px[1]:g}), fit ({fit.center_px[0]:.2f}, "
                        f"{fit.center_px[1]:.2f}); dx {dx:+.1f}, dy {dy:+.1f} px)")
    return BallCheck(fit, (float(center_px[0]), float(center_px[1])), float(radius_px), (dx, dy), dr,
                     tuple(warnings))
