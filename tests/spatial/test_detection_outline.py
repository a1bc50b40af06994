"""Ball or facing disk by the views' outlines (light_extraction.outline): a ball subtends the same
solid angle pi r^2 / D^2 from every capture position, a disk pi r^2 cos(theta) / D^2. Family seed
21 at the issue's 256 px mirror ball: its 19 % wall ball came out a disk (residuals disk 0.070,
sphere 0.078), which the two residuals cannot separate; the slope of log(Omega D^2) on
log cos(theta) can (0 for a ball, 1 for a disk)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.spatial.light_extraction.outline import OUTLINE_SURE, ball_or_disk, outline_slope
from usdibl.spatial.light_extraction.rays import RaySet
from usdibl.spatial.light_extraction.settings import LightSettings
from usdibl.spatial.light_extraction.vectors import perp_frame

LAMP_Y, WALL_Y = 100.0, 1.0
#: The issue's full-size lat-long (512 px) with a 15 cm lamp, and twice its pixels' angle (a 256 px
#: lat-long) with a 30 cm one (with 25 cm the oblique view holds 9 pixels of it: slope 0.79 +- 0.17,
#: no decision).
SIZES = {"512 px": (360.0 / 512, 0.15), "256 px": (360.0 / 256, 0.3)}

#: Probes in a room whose +X wall is at x = 3.47: one head-on, three oblique (27, 41 and 57 degrees
#: from the wall's normal as the disk's centre sees them).
PROBES = np.array([[1.5, 1.6, 0.3], [1.5, 1.6, -0.7], [1.0, 1.6, -1.8], [1.5, 1.6, 3.3]])
WALL_N = np.array([-1.0, 0.0, 0.0])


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
    """Each probe's pixels (2 x 2 supersampled) around its view of the light, 3 radii wide, with
    ``stray_share`` x its bright pixels of stray bright rays 1.3 - 3 radii off; capture positions."""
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
    d = np.concatenate(d_all)
    rays = RaySet(np.arange(y.size), np.concatenate(o_all), d, y, np.repeat(y[:, None], 3, 1), np.full(y.size, a * a))
    return rays, np.concatenate(f_all)


def _evidence(shape, c, r, pix_deg):
    """The outline evidence of a light on the plane facing the views' mean (a ball's disk fit)
    or on its own plane (a disk), as the extraction measures it."""
    rays, groups = _rays(PROBES, shape, c, r, WALL_N, pix_deg, 0.15)
    bright = rays.y >= LightSettings().bright_relative * LAMP_Y
    m = -rays.d[bright].mean(axis=0)
    m /= np.linalg.norm(m)
    return outline_slope(rays, bright, groups, c, WALL_N if shape == "disk" else m, r)


@pytest.mark.parametrize("size", sorted(SIZES))
def test_a_ball_on_a_wall_is_a_ball(size):
    pix, r = SIZES[size]
    c = np.array([3.42 - r, 1.9, 0.3])                      # 5 cm off the wall, 1.8 - 3.5 m from the probes
    ev = _evidence("sphere", c, r, pix)
    assert ev is not None and ev["views"] == 4
    assert abs(ev["slope"]) < 0.2, ev                       # measured 0.07 (512 px), -0.04 (256 px)
    assert (0.5 - ev["slope"]) / ev["slope_se"] > OUTLINE_SURE, ev
    assert ball_or_disk("disk", ev, ("rect", "disk", "sphere")) == "sphere"


@pytest.mark.parametrize("size", sorted(SIZES))
def test_a_facing_disk_seen_obliquely_is_a_disk(size):
    pix, r = SIZES[size]
    c = np.array([3.46, 1.9, 0.3])                          # on the wall, facing the room
    ev = _evidence("disk", c, r, pix)
    assert ev is not None and ev["views"] == 4
    assert abs(ev["slope"] - 1.0) < 0.2, ev                 # measured 0.91 (512 px), 1.01 (256 px)
    assert (ev["slope"] - 0.5) / ev["slope_se"] > OUTLINE_SURE, ev
    shapes = ("rect", "disk", "sphere")
    assert ball_or_disk("disk", ev, shapes, 0.0, WALL_N) == "disk"
    # tilted 20 degrees off the wall and facing the views, the axis rule alone would make it a
    # ball: its outline keeps it a disk
    tilted = np.array([-math.cos(math.radians(20.0)), 0.0, math.sin(math.radians(20.0))])
    rays, groups = _rays(PROBES, "disk", c, r, tilted, pix, 0.15)
    bright = rays.y >= LightSettings().bright_relative * LAMP_Y
    ev_t = outline_slope(rays, bright, groups, c, tilted, r)
    assert ev_t is not None and (ev_t["slope"] - 0.5) / ev_t["slope_se"] > OUTLINE_SURE, ev_t
    assert ball_or_disk("disk", ev_t, shapes, 5.0, tilted) == "disk"
    assert ball_or_disk("disk", None, shapes, 5.0, tilted) == "sphere"
    assert ball_or_disk("rect", ev, shapes, 0.0, tilted) == "rect"       # rects are not its business


def test_views_all_head_on_decide_nothing():
    c, r = np.array([3.46, 1.9, 0.3]), 0.15
    rays, groups = _rays(PROBES[:1].repeat(3, 0) + np.array([[0, 0, 0], [0, 0.05, 0], [0, -0.05, 0]]),
                         "disk", c, r, WALL_N, SIZES["512 px"][0], 0.0)
    bright = rays.y >= LightSettings().bright_relative * LAMP_Y
    ev = outline_slope(rays, bright, groups, c, WALL_N, r)
    assert ev is None or ball_or_disk("disk", ev, ("disk", "sphere")) == "disk", ev


def test_a_wall_ball_seen_from_one_side_is_a_ball():
    """Family seed 21's configuration: a ball on a wall seen from probes 45 degrees to one side,
    all within a few degrees of each other (no outline spread): its disk fit faces the views, 45
    degrees off every axis, so it is a ball; the disk on that wall, seen from the same probes, faces
    along the wall's normal, 45 degrees from the views, and stays a disk."""
    c, r = np.array([3.27, 1.9, 0.3]), 0.15
    side = np.array([-math.sqrt(0.5), 0.0, math.sqrt(0.5)])
    probes = c + 0.9 * side + np.array([[0, 0, 0], [0.1, -0.1, 0.1], [-0.1, 0.1, -0.1], [0.1, 0.1, -0.1]])
    shapes = ("rect", "disk", "sphere")
    for shape, centre in (("sphere", c), ("disk", np.array([3.46, 1.9, 0.3]))):
        rays, groups = _rays(probes, shape, centre, r, WALL_N, SIZES["512 px"][0], 0.0)
        bright = rays.y >= LightSettings().bright_relative * LAMP_Y
        m = -rays.d[bright].mean(axis=0)
        m /= np.linalg.norm(m)
        n = m if shape == "sphere" else WALL_N
        ev = outline_slope(rays, bright, groups, centre, n, r)
        if shape == "sphere":        # seen from one side, the ball's outline cannot tell
            assert ev is None or abs(ev["slope"] - 0.5) < OUTLINE_SURE * ev["slope_se"], ev
        facing = math.degrees(math.acos(min(1.0, abs(float(m @ n)))))
        assert ball_or_disk("disk", ev, shapes, facing, n) == shape, (shape, facing, ev)
