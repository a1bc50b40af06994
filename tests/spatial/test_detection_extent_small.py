"""A lamp a few pixels across: its coverage at its fitted level (extent.COVERAGE_AT_FITTED_LEVEL).

An analytic 16 x 10 cm wall rect (the room family's seed 23, whose mirror ball saw it 4.5 px
across) seen by five probes 1.6 - 2.6 m away as 1 degree pixels, 4 x 4 supersampled. Almost no
pixel lies wholly inside the outline (a footprint in from its edges), so the interior level that
:func:`extent.coverage_area` reads is missing; measured at the fitted radiance the area is right,
and where that radiance is off the power (area x radiance) still is.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_extraction import extent
from usdibl.spatial.light_extraction.rays import SampleSet
from usdibl.spatial.light_extraction.vectors import perp_frame

LAMP_Y, WALL_Y = 6000.0, 0.4            # seed 23's contrast: a 6000-nit lamp on a 0.4-nit wall
CENTRE = np.array([-3.3, 2.47, 1.21])   # on the wall x = -3.3, emitting along +X
NORMAL = np.array([1.0, 0.0, 0.0])
EX, EY = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
W, H = 0.16, 0.10
PROBES = np.array([[-1.8, 1.5, 0.4], [-1.2, 1.4, -0.4], [-0.6, 1.5, 1.2], [-1.5, 1.3, 2.0], [-2.0, 1.45, -0.6]])
PIX_DEG = 1.0
SUB = 4


def _on_lamp(o, d, w, h):
    dn = d @ NORMAL
    t = ((CENTRE - o) @ NORMAL) / np.where(dn == 0, 1e-30, dn)
    q = o + t[:, None] * d - CENTRE
    return (t > 0) & (dn < 0) & (np.abs(q @ EX) <= 0.5 * w) & (np.abs(q @ EY) <= 0.5 * h)


def _samples(w=W, h=H):
    """The probes' pixels about the lamp (gnomonic grid of PIX_DEG steps, 4 lamp radii wide)."""
    a = math.radians(PIX_DEG)
    o_all, d_all, y_all, sa_all, f_all = [], [], [], [], []
    for k, p in enumerate(PROBES):
        wv = CENTRE - p
        dist = float(np.linalg.norm(wv))
        wv = wv / dist
        u, v = perp_frame(wv)
        m = int(math.ceil(2.0 * math.hypot(w, h) / dist / a))
        gu, gv = (g.ravel() for g in np.meshgrid(np.arange(-m, m + 1) * a, np.arange(-m, m + 1) * a))

        def dirs(du, dv, gu=gu, gv=gv, wv=wv, u=u, v=v):
            d = wv[None] + np.tan(gu + du * a)[:, None] * u + np.tan(gv + dv * a)[:, None] * v
            return d / np.linalg.norm(d, axis=1, keepdims=True)

        o = np.repeat(p[None], gu.size, 0)
        offs = (np.arange(SUB) + 0.5) / SUB - 0.5
        cov = sum(_on_lamp(o, dirs(du, dv), w, h) for du in offs for dv in offs) / SUB ** 2
        tu, tv = np.tan(gu), np.tan(gv)
        sa = a * a / (np.cos(gu) ** 2 * np.cos(gv) ** 2) / (1 + tu * tu + tv * tv) ** 1.5
        o_all.append(o)
        d_all.append(dirs(0.0, 0.0))
        y_all.append(cov * LAMP_Y + (1 - cov) * WALL_Y)
        sa_all.append(sa)
        f_all.append(np.full(gu.size, k))
    y = np.concatenate(y_all)
    return SimpleNamespace(origins=np.concatenate(o_all), dirs=np.concatenate(d_all),
                           radiance=np.repeat(y[:, None], 3, axis=1), solid_angle=np.concatenate(sa_all),
                           frame=np.concatenate(f_all))


@pytest.fixture(scope="module")
def smp():
    return SampleSet(_samples(), weights=np.full(3, 1.0 / 3.0))


def _light(w, h, y=LAMP_Y, flags=()):
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = EX, EY, -NORMAL, CENTRE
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
