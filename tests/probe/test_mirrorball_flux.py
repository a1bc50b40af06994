"""A small lamp's power through a mirror ball: the ball image as the family renders it, the pixels
the spatial stage reads from it, and the flux step (``light_extraction.flux``) against the truth.

The source is analytic: a uniform disc of directions (a cone of known solid angle) or a uniform
ball lamp of known radius and radiance, over a dark uniform background, at several positions on
the ball (centre, mid, near the rim), at the family's ball sizes (96 and 256 px, radius 0.469 of
the image)."""
import math

import numpy as np
import pytest
from ball_pixels import family_ball, stage_pixels

from usdibl.probe.mirrorball import mirrorball_origins, mirrorball_pixel_sides, mirrorball_solid_angle, pixel_to_disc
from usdibl.spatial.light_extraction.flux import flux_radiance
from usdibl.spatial.light_extraction.rays import SampleSet
from usdibl.spatial.radiance_samples import RadianceSamples
from usdibl_samples.render import render_mirrorball

REFLECTANCE = 0.6


class _Cone:
    """Radiance L within ``half`` of ``axis`` (a distant uniform source), 0 elsewhere."""

    def __init__(self, axis, half, lum):
        self.axis = np.asarray(axis, float) / np.linalg.norm(axis)
        self.cos, self.lum = math.cos(half), lum

    def radiance(self, o, d):
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        return np.where((d @ self.axis >= self.cos)[:, None], self.lum, 0.0) * np.ones((1, 3))


class _Ball:
    """A uniform ball lamp (centre, radius, radiance) in front of a uniform background."""

    def __init__(self, centre, radius, lum, bg):
        self.c, self.r, self.lum, self.bg = np.asarray(centre, float), radius, lum, bg

    def radiance(self, o, d):
        w = self.c - o
        t = np.einsum("ij,ij->i", w, d)
        hit = (t > 0) & (np.einsum("ij,ij->i", w, w) - t * t <= self.r ** 2)
        return np.where(hit[:, None], self.lum, self.bg) * np.ones((1, 3))


@pytest.mark.parametrize("res, half_deg", [(96, 4.0), (256, 1.9)])
@pytest.mark.parametrize("polar_deg", [0.0, 90.0, 140.0])
def test_ball_image_carries_the_source_power(res, half_deg, polar_deg):
    """Sum of L x solid angle over the ball's pixels (all, and the stage's) = L x the cone's solid
    angle within 6 % (the render's 4 x 4 sub-samples quantise a 2 - 4 pixel source: measured 0.93 -
    1.05 at 96 px, 0.995 - 1.045 at 256 px over these positions)."""
    p = math.radians(polar_deg)
    half = math.radians(half_deg)
    radius, centre = family_ball(res)
    img = render_mirrorball(_Cone([math.sin(p), 0.0, math.cos(p)], half, 1000.0), np.eye(4), res, centre, radius,
                            radius_m=0.05, reflectance=REFLECTANCE, supersample=4)[..., 1] / REFLECTANCE
    truth = 1000.0 * 2.0 * math.pi * (1.0 - math.cos(half))
    rr, cc = np.mgrid[0:res, 0:res]
    x, y = pixel_to_disc(cc, rr, centre, radius)
    whole = float((img * mirrorball_solid_angle(x, y, 1.0 / radius ** 2)).sum())
    xs, ys, rows, cols, _ = stage_pixels(res)
    stage = float((img[rows, cols] * mirrorball_solid_angle(xs, ys, 1.0 / radius ** 2)).sum())
    assert whole / truth == pytest.approx(1.0, abs=0.06)
    assert stage / truth == pytest.approx(1.0, abs=0.06)


def _frame(lamp, pos, res, polar, supersample):
    """One capture position's radiance samples, the lamp ``polar`` radians from the camera axis."""
    radius, centre = family_ball(res)
    to = lamp.c - pos
    to /= np.linalg.norm(to)
    a = np.cross(to, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    z = math.cos(polar) * to + math.sin(polar) * np.cross(to, a)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = a, np.cross(z, a), z, pos
    img = render_mirrorball(lamp, m, res, centre, radius, radius_m=0.05, reflectance=REFLECTANCE,
                            supersample=supersample)
    xs, ys, rows, cols, d = stage_pixels(res)
    o = mirrorball_origins(xs, ys, 0.05) @ m[:3, :3].T + pos
    return o, d @ m[:3, :3].T, img[rows, cols] / REFLECTANCE, mirrorball_solid_angle(xs, ys, 1.0 / radius ** 2)


def _flux(res, polars_deg, radius_m, lum=1800.0, dist=5.0, supersample=8, seed=None, footprint=False):
    """The flux step's radiance over the truth; ``seed``: each position's azimuth and polar angle
    jittered (0 - 0.3 rad, +- 3 degrees) by that seed, the lamp on other sub-pixel spots;
    ``footprint``: the samples carry their pixels' long sides, as ``radiance_samples`` gives them."""
    lamp = _Ball([0.0, 0.0, 2.5], radius_m, lum, 2.0)
    rng = None if seed is None else np.random.default_rng(seed)
    parts = []
    for i, pol in enumerate(polars_deg):
        az = 2.0 * math.pi * i / len(polars_deg) + (0.1 * i if rng is None else rng.uniform(0.0, 0.3))
        pos = lamp.c + dist * np.array([math.cos(az), math.sin(az), -0.3]) / math.hypot(1.0, 0.3)
        pol = pol if rng is None else pol + rng.uniform(-3.0, 3.0)
        o, d, rad, sa = _frame(lamp, pos, res, math.radians(pol), supersample)
        parts.append((o, d, rad, sa, np.full(len(o), i)))
    xs, ys = stage_pixels(res)[:2]
    foot = mirrorball_pixel_sides(xs, ys, 1.0 / family_ball(res)[0])[0] if footprint else None
    smp = SampleSet(RadianceSamples(*(np.concatenate([p[j] for p in parts]) for j in range(5)),
                                    footprint=None if foot is None else np.tile(foot, len(parts))),
                    np.array([0.0, 1.0, 0.0]))
    got = flux_radiance(smp, "sphere", lamp.c, np.array([0.0, 0.0, 1.0]), 0.0, 0.0, radius_m, 0.5 * lum)
    return None if got is None else float(got[1]) / lum


@pytest.mark.parametrize("res, radius_m, polar_deg, seed, tol", [
    (256, 0.17, 140.0, 0, 0.035), (256, 0.17, 150.0, 0, 0.03),
    (96, 0.3, 0.0, None, 0.03), (96, 0.3, 90.0, None, 0.03)])
def test_flux_step_recovers_the_lamp_through_the_ball(res, radius_m, polar_deg, seed, tol):
    """flux_radiance of a ball lamp (34 cm at 5 m at 256 px, family seed 4's; 60 cm at 96 px: 3 - 4
    pixels across either way) seen by three positions near ``polar_deg`` from the camera axis,
    against the truth (5 x 5 sub-samples). Measured: 1.012 / 0.977 at 0 / 90 degrees (96 px); at
    256 px, the positions jittered by seed 0, 0.972 / 0.997 at 140 / 150 degrees, where the flux
    step before its footprint margin read 0.941 / 0.912 (a rim pixel's radial half outside the lamp's
    0.75-pixel margin; 8 x 8 sub-samples: 0.979 / 0.985 against 0.946 / 0.883)."""
    polars = [polar_deg - 2.0, polar_deg, polar_deg + 2.0] if seed is None else [polar_deg] * 3
    assert _flux(res, polars, radius_m, seed=seed, supersample=5) == pytest.approx(1.0, abs=tol)


@pytest.mark.parametrize("polar_deg, tol", [(140.0, 0.035), (150.0, 0.03)])
def test_flux_step_with_the_balls_pixel_sides(polar_deg, tol):
    """The same lamp at 256 px with the samples' own pixel sides (``RadianceSamples.footprint``, the
    flux step's footprint at least their half-diagonal): no worse than the neighbour-spacing footprint
    here (measured 0.972 / 0.998, the same to 0.001; on family seed 4 at full size, whose 34 cm lamp
    sits 149 - 164 degrees off every view's axis, the flux radiance rose 1321 -> 1423 nits, truth 1788)."""
    assert _flux(256, [polar_deg] * 3, 0.17, seed=0, supersample=5, footprint=True) == pytest.approx(1.0, abs=tol)


def test_flux_step_drops_a_view_that_loses_part_of_the_lamp():
    """Three whole views (100 degrees) and three whose lamp crosses the 160-degree mask (158):
    the partial views are dropped (their rays cover under FLUX_MIN_COVER of the lamp's cone)
    and the flux stays within 3 % of the truth (measured 0.996; with the partial views kept, as
    before the cover, 0.930)."""
    assert _flux(256, [100.0, 158.0, 101.0, 158.5, 102.0, 157.5], 0.17, supersample=5) == pytest.approx(1.0, abs=0.03)
