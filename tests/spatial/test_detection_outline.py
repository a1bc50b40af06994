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
from usdibl.spatial.light_extraction.settings import LightSettings

from lamp_views import LAMP_Y, lamp_rays

#: The issue's full-size lat-long (512 px) with a 15 cm lamp, and twice its pixels' angle (a 256 px
#: lat-long) with a 30 cm one (with 25 cm the oblique view holds 9 pixels of it: slope 0.79 +- 0.17,
#: no decision).
SIZES = {"512 px": (360.0 / 512, 0.15), "256 px": (360.0 / 256, 0.3)}

#: Probes in a room whose +X wall is at x = 3.47: one head-on, three oblique (27, 41 and 57 degrees
#: from the wall's normal as the disk's centre sees them).
PROBES = np.array([[1.5, 1.6, 0.3], [1.5, 1.6, -0.7], [1.0, 1.6, -1.8], [1.5, 1.6, 3.3]])
WALL_N = np.array([-1.0, 0.0, 0.0])


def _evidence(shape, c, r, pix_deg):
    """The outline evidence of a light on the plane facing the views' mean (a ball's disk fit)
    or on its own plane (a disk), as the extraction measures it."""
    rays, groups = lamp_rays(PROBES, shape, c, r, WALL_N, pix_deg, 0.15)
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
    rays, groups = lamp_rays(PROBES, "disk", c, r, tilted, pix, 0.15)
    bright = rays.y >= LightSettings().bright_relative * LAMP_Y
    ev_t = outline_slope(rays, bright, groups, c, tilted, r)
    assert ev_t is not None and (ev_t["slope"] - 0.5) / ev_t["slope_se"] > OUTLINE_SURE, ev_t
    assert ball_or_disk("disk", ev_t, shapes, 5.0, tilted) == "disk"
    assert ball_or_disk("disk", None, shapes, 5.0, tilted) == "sphere"
    assert ball_or_disk("rect", ev, shapes, 0.0, tilted) == "rect"       # rects are not its business


def test_views_all_head_on_decide_nothing():
    c, r = np.array([3.46, 1.9, 0.3]), 0.15
    rays, groups = lamp_rays(PROBES[:1].repeat(3, 0) + np.array([[0, 0, 0], [0, 0.05, 0], [0, -0.05, 0]]),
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
        rays, groups = lamp_rays(probes, shape, centre, r, WALL_N, SIZES["512 px"][0], 0.0)
        bright = rays.y >= LightSettings().bright_relative * LAMP_Y
        m = -rays.d[bright].mean(axis=0)
        m /= np.linalg.norm(m)
        n = m if shape == "sphere" else WALL_N
        ev = outline_slope(rays, bright, groups, centre, n, r)
        if shape == "sphere":        # seen from one side, the ball's outline cannot tell
            assert ev is None or abs(ev["slope"] - 0.5) < OUTLINE_SURE * ev["slope_se"], ev
        facing = math.degrees(math.acos(min(1.0, abs(float(m @ n)))))
        assert ball_or_disk("disk", ev, shapes, facing, n) == shape, (shape, facing, ev)
