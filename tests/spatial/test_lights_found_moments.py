"""Unresolved lamps placed and sized by their views' image moments (light_extraction.flux,
"Size from the moments"): the centre where the views' image centroids meet, a ball told from a
planar lamp by how its views' flux follows their obliquity, its radius or area from the second
moments less the pixel's, its radiance from the flux over that size.

Analytic lamps over a 1-nit background, each view rendered with 2 x 2 (lat-long) or 4 x 4
(mirror ball) sub-samples: family seed 11's class (a ball and a wall rect 2.7 - 2.8 px across in
512-px lat-longs, here at 256 px and twice the size), and family seed 4's (a 34 cm ball 150
degrees off a 256-px mirror ball's axis: each rim pixel some 2.5 ball radii long, 0.1 wide).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from ball_pixels import family_ball, stage_pixels

from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.probe.mirrorball import mirrorball_origins, mirrorball_pixel_sides, mirrorball_solid_angle
from usdibl.spatial.light_extraction.flux import (MOMENT_BALL_SLOPE, flux_radiance, flux_views, moment_area,
                                                  moment_centre, moment_radius, obliquity_slope)
from usdibl.spatial.light_extraction.rays import SampleSet
from usdibl.spatial.radiance_samples import RadianceSamples

WIDTH = 256
BG = 1.0
LUM = 200.0
GREEN = np.array([0.0, 1.0, 0.0])      # luminance weights of the grey test radiance


class _Ball:
    def __init__(self, c, r):
        self.c, self.r = np.asarray(c, float), r

    def hit(self, o, d):
        w = self.c - o
        t = np.einsum("ij,ij->i", w, d)
        return (t > 0) & (np.einsum("ij,ij->i", w, w) - t * t <= self.r ** 2)


class _Rect:
    """A square lamp of side ``a`` in the plane z = c_z, facing -z (towards the views)."""

    def __init__(self, c, a):
        self.c, self.a = np.asarray(c, float), a

    def hit(self, o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.c[2] - o[:, 2]) / d[:, 2]
        p = o + t[:, None] * d
        return (t > 0) & (np.abs(p[:, 0] - self.c[0]) <= self.a / 2) & (np.abs(p[:, 1] - self.c[1]) <= self.a / 2)


def _latlong_views(lamp, positions) -> SampleSet:
    """Every pixel of a ``WIDTH`` lat-long at each position: the lamp's LUM where a sub-sample hits
    it, BG elsewhere (2 x 2 sub-samples a pixel)."""
    h = WIDTH // 2
    d_c = latlong_directions(WIDTH, h, np.float64).reshape(-1, 3)
    sub = [latlong_directions(2 * WIDTH, 2 * h, np.float64)[i::2, j::2].reshape(-1, 3) for i in (0, 1) for j in (0, 1)]
    sa = np.broadcast_to(latlong_solid_angles(WIDTH, h).reshape(h, -1), (h, WIDTH)).reshape(-1)
    parts = []
    for k, p in enumerate(positions):
        o = np.repeat(np.asarray(p, float)[None], d_c.shape[0], 0)
        y = BG + (LUM - BG) * sum(lamp.hit(o, s).astype(float) for s in sub) / 4.0
        parts.append((o, d_c, np.repeat(y[:, None], 3, 1), sa, np.full(d_c.shape[0], k)))
    cat = [np.concatenate([q[j] for q in parts]) for j in range(5)]
    return SampleSet(RadianceSamples(cat[0], cat[1].astype(np.float32), cat[2].astype(np.float32),
                                     cat[3].astype(np.float32), cat[4].astype(np.int32)), GREEN)


def _positions(centre, dist, spread):
    """Nine positions about ``dist`` in front (-z) of ``centre``, ``spread`` metres apart."""
    g = (-spread, 0.0, spread)
    return [np.asarray(centre) + np.array([x, y, -dist + 0.3 * x]) for x in g for y in g]


def test_unresolved_ball_placed_shaped_and_sized_by_its_moments():
    """Seed 11's class: a ball 2.8 px across its nearest view. Started from a fit 3 cm off its
    centre and fitted as a rect of a fifth of its area (as the ray fit left seed 11's ball), the
    moments put it within 1 cm, call it a ball (flux slope on obliquity about 0), its radius
    within 6 % and its radiance within 10 %."""
    ball = _Ball([0.3, 1.9, 2.5], 0.085)
    smp = _latlong_views(ball, _positions(ball.c, 2.2, 1.0))
    start = ball.c + np.array([0.02, -0.01, -0.03])
    normal = np.array([0.0, 0.0, -1.0])
    side = math.sqrt(0.2 * 4 * math.pi) * ball.r
    views = flux_views(smp, "rect", start, normal, side, side, 0.0, 0.5 * LUM)
    assert len(views) >= 6
    c = moment_centre(views)
    assert np.linalg.norm(c - ball.c) < 0.01
    views = flux_views(smp, "rect", c, normal, side, side, 0.0, 0.5 * LUM)
    assert obliquity_slope(views, np.array([0.3, 0.0, -1.0]) / math.hypot(0.3, 1.0)) < MOMENT_BALL_SLOPE
    r = moment_radius(views)
    assert r == pytest.approx(ball.r, rel=0.06)
    views = flux_views(smp, "sphere", c, normal, 2 * r, 2 * r, r, 0.5 * LUM)
    got = flux_radiance(smp, "sphere", c, normal, 2 * r, 2 * r, r, 0.5 * LUM, views)
    assert float(got[1]) == pytest.approx(LUM, rel=0.10)


def test_unresolved_rect_keeps_its_plane_and_takes_its_area():
    """A square wall lamp 2.8 px across, seen from eight positions up to 55 degrees off its normal: the flux follows
    the obliquity (slope over MOMENT_BALL_SLOPE: not a ball), the moments' area is within 20 % of
    its own (the issue's bar is 25 %) from a fit 30 % short, and its radiance within 15 %."""
    rect = _Rect([0.3, 1.9, 2.5], 0.15)
    rng = np.random.default_rng(1)     # the views on other sub-pixel spots of the lamp (a regular
    pos = [rect.c + np.array([rng.uniform(-2.2, 2.2), rng.uniform(-0.6, 0.6), -rng.uniform(1.4, 2.0)])
           for _ in range(8)]          # grid of views moved with it read 24 % small: one phase)
    smp = _latlong_views(rect, pos)
    normal = np.array([0.0, 0.0, -1.0])
    side = math.sqrt(0.7) * rect.a
    views = flux_views(smp, "rect", rect.c + np.array([0.0, 0.0, -0.03]), normal, side, side, 0.0, 0.5 * LUM)
    c = moment_centre(views)
    assert np.linalg.norm(c - rect.c) < 0.02
    views = flux_views(smp, "rect", c, normal, side, side, 0.0, 0.5 * LUM)
    assert obliquity_slope(views, normal) > MOMENT_BALL_SLOPE
    a = moment_area(views, "rect", normal)
    assert a == pytest.approx(rect.a ** 2, rel=0.20)
    k = math.sqrt(a)
    got = flux_radiance(smp, "rect", c, normal, k, k, 0.0, 0.5 * LUM)
    assert float(got[1]) == pytest.approx(LUM, rel=0.15)


def _ball_views(ball, res=256, polar_deg=150.0):
    """Three mirror-ball frames 5 m from the ball, the ball ``polar_deg`` off each camera's axis
    (4 x 4 sub-samples; the samples carry their pixels' long sides, as radiance_samples gives them)."""
    from usdibl_samples.render import render_mirrorball

    radius, centre = family_ball(res)
    xs, ys, rows, cols, d = stage_pixels(res)

    class _Scene:
        def radiance(self, o, dd):
            return np.where(ball.hit(o, dd)[:, None], LUM, BG) * np.ones((1, 3))

    parts = []
    for i, az in enumerate((0.2, 2.3, 4.4)):
        pos = ball.c + 5.0 * np.array([math.cos(az), math.sin(az), -0.3]) / math.hypot(1.0, 0.3)
        to = (ball.c - pos) / np.linalg.norm(ball.c - pos)
        a = np.cross(to, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        p = math.radians(polar_deg)
        z = math.cos(p) * to + math.sin(p) * np.cross(to, a)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = a, np.cross(z, a), z, pos
        img = render_mirrorball(_Scene(), m, res, centre, radius, radius_m=0.05, reflectance=1.0, supersample=4)
        o = mirrorball_origins(xs, ys, 0.05) @ m[:3, :3].T + pos
        parts.append((o, d @ m[:3, :3].T, img[rows, cols], mirrorball_solid_angle(xs, ys, 1.0 / radius ** 2),
                      np.full(len(o), i)))
    foot = mirrorball_pixel_sides(xs, ys, 1.0 / radius)[0]
    cat = [np.concatenate([q[j] for q in parts]) for j in range(5)]
    return SampleSet(RadianceSamples(cat[0], cat[1].astype(np.float32), cat[2].astype(np.float32),
                                     cat[3].astype(np.float32), cat[4].astype(np.int32),
                                     footprint=np.tile(foot, 3).astype(np.float32)), GREEN)


def test_rim_ball_radius_from_the_short_side_of_its_pixels():
    """Seed 4's class: at the ball's rim a pixel is long along the ball's radius (here about 2.5
    lamp radii) and thin across it. Started from a radius 8.5 % large (the ray fit's on seed 4),
    the moments along the pixels' short side give the radius within 5 %, and the flux over it the
    radiance within 6 % (over the fit's radius it reads 12 % or more low)."""
    ball = _Ball([0.0, 0.0, 2.5], 0.17)
    smp = _ball_views(ball)
    normal = np.array([0.0, 0.0, 1.0])
    r0 = 1.085 * ball.r
    views = flux_views(smp, "sphere", ball.c, normal, 2 * r0, 2 * r0, r0, 0.5 * LUM)
    assert len(views) == 3
    assert max(fv.sides[1] / fv.sides[0] for fv in views) > 10.0      # the rim's sheared pixels
    r = moment_radius(views)
    assert r == pytest.approx(ball.r, rel=0.05)
    before = float(flux_radiance(smp, "sphere", ball.c, normal, 2 * r0, 2 * r0, r0, 0.5 * LUM, views)[1])
    views = flux_views(smp, "sphere", ball.c, normal, 2 * r, 2 * r, r, 0.5 * LUM)
    after = float(flux_radiance(smp, "sphere", ball.c, normal, 2 * r, 2 * r, r, 0.5 * LUM, views)[1])
    assert after == pytest.approx(LUM, rel=0.06)
    assert before < 0.88 * LUM
