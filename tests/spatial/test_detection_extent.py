"""A planar light's extent from its pixels' coverage (light_extraction/extent.py, seventh session).

An analytic rect lamp on a ceiling, seen by four probes as coarse (2.8 degree, a 128 px
lat-long's) pixels, each 4 x 4 supersampled: a pixel's radiance is its covered share of the
lamp's plus the rest of the ceiling's. The bright-threshold rect fit (shape.shape_fits on the
true plane) is 5 - 10 % off in area here; the coverage sum is within 2 %.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_extraction import extent
from usdibl.spatial.light_extraction.rays import SampleSet
from usdibl.spatial.light_extraction.settings import LightSettings
from usdibl.spatial.light_extraction.shape import shape_fits
from usdibl.spatial.light_extraction.vectors import perp_frame

from lamp_views import rect_lamp_samples

LAMP_Y, CEILING_Y = 12.0, 0.6           # the take family's contrast (lamps ~10 - 20 x the ceiling)
CENTRE = np.array([0.3, 2.8, -0.2])     # the lamp's centre on the ceiling (y = 2.8), emitting down
NORMAL = np.array([0.0, -1.0, 0.0])
EX, EY = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
W, H = 0.62, 0.31                       # true extent, m
PROBES = np.array([[0.0, 1.4, 0.0], [0.6, 1.3, -0.5], [-0.4, 1.5, -0.7], [0.9, 1.45, 0.4]])
PIX_DEG = 2.8                           # 360 / 128
SUB = 4


def _samples():
    """The probes' pixels around the lamp (gnomonic grid of PIX_DEG steps, 3 lamp radii wide)."""
    return rect_lamp_samples(PROBES, CENTRE, NORMAL, EX, EY, W, H, pix_deg=PIX_DEG, lamp_y=LAMP_Y,
                             surround_y=CEILING_Y, sub=SUB, reach=1.5)


@pytest.fixture(scope="module")
def smp():
    return SampleSet(_samples(), weights=np.full(3, 1.0 / 3.0))


def _threshold_fit(smp):
    """The extraction's bright-threshold rect fit on the true plane: (width, height) along EX/EY."""
    rays = smp.near(CENTRE, 1.2 * math.hypot(W, H))
    s = LightSettings()
    bright = rays.y >= s.bright_relative * LAMP_Y
    clear = np.abs(rays.y / LAMP_Y - s.bright_relative) > 0.05
    fits, _, _, _ = shape_fits(rays, bright, clear, CENTRE, NORMAL, 1.2 * math.hypot(W, H), s, smp.frame[rays.idx])
    f = fits["rect"]
    u, v = perp_frame(NORMAL)
    ax = f.axes[0, 0] * u + f.axes[0, 1] * v
    w, h = (float(f.extent[0]), float(f.extent[1])) if abs(ax @ EX) > 0.7 else (float(f.extent[1]), float(f.extent[0]))
    return w, h


def test_coverage_area_is_within_2_percent_where_the_threshold_fit_is_off(smp):
    w_fit, h_fit = _threshold_fit(smp)
    fit_err = w_fit * h_fit / (W * H) - 1.0
    assert abs(fit_err) > 0.04, f"the threshold fit is {fit_err:+.3f} off: the case tests nothing"
    # measured on the threshold fit's outline (its own, wrong edges): the window still holds every lamp pixel
    cov = extent.coverage_area(smp, "rect", CENTRE, NORMAL, EX, EY, w_fit, h_fit, 0.0)
    assert cov is not None and cov.per_view.size == len(PROBES)
    assert abs(cov.median / (W * H) - 1.0) < 0.02, (cov.median / (W * H), fit_err)
    assert np.all(np.abs(cov.per_view / (W * H) - 1.0) < 0.03)
    assert cov.agree
    assert abs(cov.surround - CEILING_Y) < 1e-9


def _light(w, h, flags=()):
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = EX, EY, -NORMAL, CENTRE
    return AreaLight(shape="rect", world_from_light=m, width=w, height=h, radius=0.5 * math.hypot(w, h),
                     radiance=np.full(3, LAMP_Y), texture=np.full((2, 2, 3), LAMP_Y, np.float32), flags=flags)


def test_rescaled_light_keeps_centre_aspect_and_radiance_and_gets_the_true_area(smp):
    w_fit, h_fit = _threshold_fit(smp)
    got = extent.rescaled_to_coverage(_light(w_fit, h_fit), smp)
    assert "extent-coverage" in got.flags
    assert abs(got.width * got.height / (W * H) - 1.0) < 0.02
    assert got.width / got.height == pytest.approx(w_fit / h_fit, rel=1e-9)
    np.testing.assert_allclose(got.centre, CENTRE)
    np.testing.assert_allclose(got.radiance, LAMP_Y)
    assert got.stats["coverage"]["fitted_area_m2"] == pytest.approx(w_fit * h_fit)
    # a light whose radiance came from its pixels' flux keeps its power (area x radiance)
    fl = extent.rescaled_to_coverage(_light(w_fit, h_fit, ("flux-radiance",)), smp)
    assert fl.width * fl.height * fl.radiance[0] == pytest.approx(w_fit * h_fit * LAMP_Y, rel=1e-9)


def test_switch_is_on_by_default():
    assert extent.EXTENT_FROM_COVERAGE is True


def test_a_light_fitted_tilted_off_its_ceiling_is_measured_levelled(smp):
    """On a plane 8 degrees off the lamp's the views' parallax makes their areas disagree; the
    levelled plane (where the stage mounts the light later) is kept and gives the true area."""
    w_fit, h_fit = _threshold_fit(smp)
    a = math.radians(8.0)
    ey_t = math.cos(a) * EY + math.sin(a) * np.array([0.0, 1.0, 0.0])
    n_t = np.cross(EX, ey_t)            # emission direction, 8 degrees off straight down
    n_t = n_t if n_t @ NORMAL > 0 else -n_t
    tilted = extent.coverage_area(smp, "rect", CENTRE, n_t, EX, ey_t, w_fit, h_fit, 0.0)
    light = _light(w_fit, h_fit)
    m = np.asarray(light.world_from_light).copy()
    m[:3, 1], m[:3, 2] = ey_t, -n_t
    got = extent.rescaled_to_coverage(replace(light, world_from_light=m), smp)
    assert got.stats["coverage"]["plane"] == "levelled"
    assert tilted is None or tilted.spread > got.stats["coverage"]["spread"]
    assert abs(got.width * got.height / (W * H) - 1.0) < 0.02
