"""A lamp a few pixels across: its coverage at its fitted level (extent.COVERAGE_AT_FITTED_LEVEL).

An analytic 16 x 10 cm wall rect (the room family's seed 23, whose mirror ball saw it 4.5 px
across) seen by five probes 1.6 - 2.6 m away as 1 degree pixels, 4 x 4 supersampled. Almost no
pixel lies wholly inside the outline (a footprint in from its edges), so the interior level that
:func:`extent.coverage_area` reads is missing; measured at the fitted radiance the area is right,
and where that radiance is off the power (area x radiance) still is.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_extraction import extent
from usdibl.spatial.light_extraction.rays import SampleSet

from lamp_views import rect_lamp_samples

LAMP_Y, WALL_Y = 6000.0, 0.4            # seed 23's contrast: a 6000-nit lamp on a 0.4-nit wall
CENTRE = np.array([-3.3, 2.47, 1.21])   # on the wall x = -3.3, emitting along +X
NORMAL = np.array([1.0, 0.0, 0.0])
EX, EY = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
W, H = 0.16, 0.10
PROBES = np.array([[-1.8, 1.5, 0.4], [-1.2, 1.4, -0.4], [-0.6, 1.5, 1.2], [-1.5, 1.3, 2.0], [-2.0, 1.45, -0.6]])
PIX_DEG = 1.0
SUB = 4


def _samples(w=W, h=H, centre=CENTRE, normal=NORMAL, ex=EX, ey=EY, probes=PROBES, pix_deg=PIX_DEG,
             lamp_y=LAMP_Y, wall_y=WALL_Y):
    """The probes' pixels about the lamp (gnomonic grid of pix_deg steps, 4 lamp radii wide)."""
    return rect_lamp_samples(probes, centre, normal, ex, ey, w, h, pix_deg=pix_deg, lamp_y=lamp_y,
                             surround_y=wall_y, sub=SUB, reach=2.0)


@pytest.fixture(scope="module")
def smp():
    return SampleSet(_samples(), weights=np.full(3, 1.0 / 3.0))


def _light(w, h, y=LAMP_Y, flags=(), centre=CENTRE, normal=NORMAL, ex=EX, ey=EY):
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ex, ey, -normal, centre
    return AreaLight(shape="rect", world_from_light=m, width=w, height=h, radius=0.5 * math.hypot(w, h),
                     radiance=np.full(3, y), texture=np.full((2, 2, 3), y, np.float32), flags=flags)


def test_the_lamp_has_no_interior_level_to_read(smp):
    # the case this rule is for: the interior measurement is missing (a fit 13 % small, seed 23's)
    k = math.sqrt(0.87)
    assert extent.coverage_area(smp, "rect", CENTRE, NORMAL, EX, EY, k * W, k * H, 0.0) is None
    cov = extent.coverage_area(smp, "rect", CENTRE, NORMAL, EX, EY, k * W, k * H, 0.0, y_light=LAMP_Y)
    assert cov is not None and cov.per_view.size == len(PROBES) and cov.agree
    assert abs(cov.median / (W * H) - 1.0) < 0.03, cov.median / (W * H)


@pytest.mark.parametrize("scale", [0.87, 1.15])
def test_a_small_lamp_is_rescaled_at_its_fitted_level(smp, scale):
    k = math.sqrt(scale)
    got = extent.rescaled_to_coverage(_light(k * W, k * H), smp)
    assert "extent-coverage" in got.flags and got.stats["coverage"]["level"] == "fitted"
    assert abs(got.width * got.height / (W * H) - 1.0) < 0.03, got.width * got.height / (W * H)
    np.testing.assert_allclose(got.radiance, LAMP_Y)
    assert got.width / got.height == pytest.approx(W / H, rel=1e-9)


@pytest.mark.parametrize("level", [0.8, 0.9])
def test_a_low_fitted_level_keeps_the_power(smp, level):
    """A fitted radiance 10 - 20 % low: the area comes out larger and area x radiance within 3 %."""
    got = extent.rescaled_to_coverage(_light(0.93 * W, 0.93 * H, level * LAMP_Y), smp)
    assert got.width * got.height > W * H * 1.05
    assert abs(got.width * got.height * got.radiance[0] / (W * H * LAMP_Y) - 1.0) < 0.03


def test_off_or_flux_radiance_the_light_stays_as_fitted(smp, monkeypatch):
    k = math.sqrt(0.87)
    flux = extent.rescaled_to_coverage(_light(k * W, k * H, flags=("flux-radiance",)), smp)
    assert flux.width == pytest.approx(k * W) and "extent-coverage" not in flux.flags
    monkeypatch.setattr(extent, "COVERAGE_AT_FITTED_LEVEL", False)
    off = extent.rescaled_to_coverage(_light(k * W, k * H), smp)
    assert off.width == pytest.approx(k * W) and "extent-coverage" not in off.flags


def test_a_resolved_lamp_still_reads_its_interior_level():
    """At twice the size (32 x 20 cm: pixels wholly inside) the interior level is read, not the fit's."""
    big = SampleSet(_samples(2 * W, 2 * H), weights=np.full(3, 1.0 / 3.0))
    got = extent.rescaled_to_coverage(_light(1.8 * W, 1.8 * H, 0.9 * LAMP_Y), big)
    assert got.stats["coverage"]["level"] == "interior"
    assert abs(got.width * got.height / (4 * W * H) - 1.0) < 0.03


# --- a hanging panel fitted tilted (extent.LEVEL_MAX_DEG, TURN_TO_LEVEL) -------------------------
#: The family's seed 17 light_4: a 0.20 x 0.73 m rect hanging 40 cm under a 2.7 m ceiling,
#: emitting down, seen from 2 - 3.5 m (its plane search landed 15 - 21 degrees tilted).
PANEL_C = np.array([-3.4, 2.27, 0.48])
PANEL_W, PANEL_H = 0.73, 0.20                  # along X (width) and Z
DOWN = np.array([0.0, -1.0, 0.0])
PANEL_PROBES = np.array([[-1.0, 1.3, 0.0], [-1.5, 1.5, 1.5], [-0.5, 1.4, -1.0], [-2.0, 0.6, -1.2],
                         [-0.8, 0.7, 1.8], [-1.8, 1.45, 2.6]])


def _tilted(deg, about=np.array([1.0, 0.0, 0.0])):
    """DOWN, EX' and EZ' turned by ``deg`` about ``about`` (Rodrigues)."""
    a = math.radians(deg)
    k = about / np.linalg.norm(about)
    rot = lambda v: v * math.cos(a) + np.cross(k, v) * math.sin(a) + k * (k @ v) * (1 - math.cos(a))
    return rot(DOWN), rot(np.array([1.0, 0.0, 0.0])), rot(np.array([0.0, 0.0, 1.0]))


@pytest.fixture(scope="module")
def panel():
    return SampleSet(_samples(PANEL_W, PANEL_H, PANEL_C, DOWN, np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                              PANEL_PROBES, 0.7, 15.0, 0.5), weights=np.full(3, 1.0 / 3.0))


@pytest.mark.parametrize("deg", [18.0, 24.0])
def test_a_panel_fitted_tilted_is_turned_onto_the_plane_its_views_agree_on(panel, deg):
    n, ex, ey = _tilted(deg)
    fit = _light(0.97 * PANEL_W, 0.7 * PANEL_H, 15.0, centre=PANEL_C, normal=n, ex=ex, ey=-np.cross(n, ex))
    tilted = extent.coverage_area(panel, "rect", PANEL_C, n, ex, -np.cross(n, ex), fit.width, fit.height, 0.0)
    assert tilted is None or tilted.spread > extent.AGREE_SPREAD, tilted       # the case: the fitted plane disagrees
    got = extent.rescaled_to_coverage(fit, panel)
    assert got.stats["coverage"]["plane"] == "tilted-level" and "levelled-by-coverage" in got.flags
    assert got.stats["coverage"]["turned_deg"] == pytest.approx(deg, abs=1e-6)
    assert got.stats["coverage"]["fitted_spread"] > extent.AGREE_SPREAD >= got.stats["coverage"]["spread"]
    # the layer says so: an unsure token with its reason on the light's prim (spatial/lights.py)
    from usdibl.spatial.lights import _annotated
    custom = _annotated(got, "test").custom
    assert "plane_levelled" in custom["unsure"] and f"{deg:.0f} degrees off" in custom["unsure_reason"]
    assert math.degrees(math.acos(min(1.0, float(got.emission_direction @ DOWN)))) < 0.01
    m = np.asarray(got.world_from_light)
    assert np.dot(np.cross(m[:3, 0], m[:3, 1]), m[:3, 2]) > 0.999        # right-handed, emits along local -Z
    assert abs(got.width * got.height / (PANEL_W * PANEL_H) - 1.0) < 0.03
    np.testing.assert_allclose(got.centre, PANEL_C)
    monkey = extent.TURN_TO_LEVEL
    try:
        extent.TURN_TO_LEVEL = False
        kept = extent.rescaled_to_coverage(fit, panel)
        np.testing.assert_allclose(kept.emission_direction, n, atol=1e-9)
    finally:
        extent.TURN_TO_LEVEL = monkey


def test_a_panel_tilted_on_purpose_keeps_its_tilt():
    """The same panel really turned 20 degrees: its fitted plane's views agree, the level one is
    not taken, and the area comes from the tilted plane."""
    n, ex, ez = _tilted(20.0)
    smp = SampleSet(_samples(PANEL_W, PANEL_H, PANEL_C, n, ex, ez, PANEL_PROBES, 0.7, 15.0, 0.5),
                    weights=np.full(3, 1.0 / 3.0))
    fit = _light(0.95 * PANEL_W, 0.9 * PANEL_H, 15.0, centre=PANEL_C, normal=n, ex=ex, ey=-np.cross(n, ex))
    got = extent.rescaled_to_coverage(fit, smp)
    assert got.stats["coverage"]["plane"] == "fitted" and "levelled-by-coverage" not in got.flags
    np.testing.assert_allclose(got.emission_direction, n, atol=1e-9)
    assert abs(got.width * got.height / (PANEL_W * PANEL_H) - 1.0) < 0.03
