"""Sphere or disk whatever the resolution (light_extraction.shape.prefer_sphere): a disk hanging in
the open stays a disk at 128 px and at 512 px lat-long pixels, among stray bright rays that bring
the sphere's residual near the disk's (family seed 14 at 512 px: its hanging 0.81 m disk became a
ball, sphere 0.319 against disk 0.140); a ball hung near a wall stays a ball at both."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.spatial.light_extraction.rays import RaySet
from usdibl.spatial.light_extraction.settings import LightSettings
from usdibl.spatial.light_extraction.shape import SPHERE_EDGE_PX, prefer_sphere, shape_fits, span_px
from usdibl.spatial.light_extraction.vectors import perp_frame

LAMP_Y, WALL_Y = 100.0, 1.0
PIXEL_DEG = {"128 px": 360.0 / 128, "512 px": 360.0 / 512}


def _hits(shape, o, d, c, r, n):
    """Whether the rays (o, d) hit the ball, or the disk's front (normal n), of centre c, radius r."""
    if shape == "sphere":
        w = c - o
        t = np.einsum("ij,ij->i", w, d)
        return (t > 0) & (np.einsum("ij,ij->i", w, w) - t * t <= r * r)
    dn = d @ n
    t = ((c - o) @ n) / np.where(np.abs(dn) > 1e-12, dn, 1e-12)
    return (t > 0) & (dn < 0) & (np.linalg.norm(o + t[:, None] * d - c, axis=1) <= r)


def _rays(probes, shape, c, r, n, pix_deg, stray_share, seed=0):
    """Each probe's pixels (2 x 2 supersampled) around its view of the light, 3 radii wide, and
    ``stray_share`` x the bright pixels of stray bright rays passing 1.3 - 3 radii off the light
    (another lamp's, or the glow a bright threshold takes in), their capture positions."""
    rng = np.random.default_rng(seed)
    a = math.radians(pix_deg)
    o_all, d_all, y_all, f_all = [], [], [], []
    for k, p in enumerate(probes):
        w = c - p
        dist = float(np.linalg.norm(w))
        w = w / dist
        u, v = perp_frame(w)
        m = int(math.ceil(3.0 * r / dist / a))
        gu, gv = (g.ravel() for g in np.meshgrid(np.arange(-m, m + 1) * a, np.arange(-m, m + 1) * a))

        def dirs(du, dv, gu=gu, gv=gv, w=w, u=u, v=v):
            d = w[None] + np.tan(gu + du * a)[:, None] * u + np.tan(gv + dv * a)[:, None] * v
            return d / np.linalg.norm(d, axis=1, keepdims=True)

        o = np.repeat(p[None], gu.size, 0)
        cov = sum(_hits(shape, o, dirs(du, dv), c, r, n) for du in (-0.25, 0.25) for dv in (-0.25, 0.25)) / 4.0
        y = cov * LAMP_Y + (1 - cov) * WALL_Y
        d = dirs(0.0, 0.0)
        rho = np.hypot(np.tan(gu), np.tan(gv)) * dist
        ring = np.flatnonzero((rho > 1.3 * r) & (rho < 3.0 * r))
        stray = rng.choice(ring, size=min(ring.size, int(stray_share * np.count_nonzero(cov > 0.5))), replace=False)
        y[stray] = LAMP_Y
        o_all.append(o)
        d_all.append(d)
        y_all.append(y)
        f_all.append(np.full(y.size, k))
    y = np.concatenate(y_all)
    rays = RaySet(np.arange(y.size), np.concatenate(o_all), np.concatenate(d_all), y, np.repeat(y[:, None], 3, 1),
                  np.full(y.size, a * a))
    return rays, np.concatenate(f_all)


def _decide(probes, shape, c, r, n, pix_deg, stray_share):
    """The shape the fits choose on the light's plane (a ball's: facing the mean view), before
    and after the span rule, and the fits' residuals and span."""
    rays, groups = _rays(probes, shape, c, r, n, pix_deg, stray_share)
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
