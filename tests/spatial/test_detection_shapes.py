"""Sphere or disk whatever the resolution (light_extraction.shape.prefer_sphere): a disk hanging in
the open stays a disk at 128 px and at 512 px lat-long pixels, among stray bright rays that bring
the sphere's residual near the disk's (family seed 14 at 512 px: its hanging 0.81 m disk became a
ball, sphere 0.319 against disk 0.140); a ball hung near a wall stays a ball at both."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.spatial.light_extraction.settings import LightSettings
from usdibl.spatial.light_extraction.shape import SPHERE_EDGE_PX, prefer_sphere, shape_fits, span_px

from lamp_views import LAMP_Y, lamp_rays

PIXEL_DEG = {"128 px": 360.0 / 128, "512 px": 360.0 / 512}


def _decide(probes, shape, c, r, n, pix_deg, stray_share):
    """The shape the fits choose on the light's plane (a ball's: facing the mean view), before
    and after the span rule, and the fits' residuals and span."""
    rays, groups = lamp_rays(probes, shape, c, r, n, pix_deg, stray_share)
    s = LightSettings()
    bright = rays.y >= s.bright_relative * LAMP_Y
    clear = np.abs(rays.y / LAMP_Y - s.bright_relative) > 0.05
    m = -rays.d[bright].mean(axis=0)
    m /= np.linalg.norm(m)
    plane_n = n if shape == "disk" else m
    fits, res, _, _ = shape_fits(rays, bright, clear, c, plane_n, 3.0 * r, s, groups)
    facing = math.degrees(math.acos(min(1.0, abs(float(m @ plane_n)))))
    best = min(("disk", "sphere"), key=lambda k: res[k])
    span = span_px(rays, bright, c, r)
    return prefer_sphere(best, res, facing), prefer_sphere(best, res, facing, span), res, span


@pytest.mark.parametrize("size", sorted(PIXEL_DEG))
def test_a_disk_hanging_in_the_open_stays_a_disk(size):
    probes = np.array([[x, 1.6, z] for x in (-1.0, 1.0) for z in (-1.0, 1.0)])
    c, r = np.array([0.1, 2.9, 0.2]), 0.4                   # 1.3 m above the probes, facing down
    old, new, res, span = _decide(probes, "disk", c, r, np.array([0.0, -1.0, 0.0]), PIXEL_DEG[size], 0.15)
    # the strays bring the sphere within the ratio (old rule: a ball) ...
    assert old == "sphere" and res["sphere"] < 3.5 * res["disk"], res
    # ... but it leaves far more unexplained than its outline's pixels: a disk at both sizes
    assert new == "disk" and res["sphere"] > SPHERE_EDGE_PX / span, (res, span)
    assert span > 8                                         # measured 9.2 at 128 px, 37 at 512 px


@pytest.mark.parametrize("size", sorted(PIXEL_DEG))
def test_a_ball_near_a_wall_stays_a_ball(size):
    probes = np.array([[x, 1.5, z] for x in (-0.75, 0.75) for z in (-0.75, 0.75)])
    c, r = np.array([3.2, 1.9, 0.4]), 0.12                  # 27 cm from a wall at x = 3.47, 3.2 m away
    old, new, res, span = _decide(probes, "sphere", c, r, None, PIXEL_DEG[size], 0.15)
    assert new == "sphere" == old, res
    assert res["sphere"] <= SPHERE_EDGE_PX / span, (res, span)
