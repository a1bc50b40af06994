"""A mirror-ball pixel near the rim is long along the ball's radius: its angular sides
(``mirrorball_pixel_sides``) against the directions of its neighbouring pixels, and a lamp seen near
the rim of the ball, in front of a wall, reprojected onto the wall (``reproject``'s halo test) with
each pixel's long side (``RadianceSamples.footprint_solid_angle``) against ``sqrt(solid angle)``.

The scene is analytic: a uniform ball lamp (34 cm, 1800 nits, family seed 4's) 30 cm in front of a
uniform wall (1 nit), seen by six ball positions 150 - 156 degrees from the camera axis at the
family's full ball size (256 px, radius 0.469 of the image), rendered as the family renders a ball
(``usdibl_samples.render.render_mirrorball``)."""
import math

import numpy as np
import pytest

from usdibl.probe.mirrorball import (mirrorball_origins, mirrorball_pixel_sides, mirrorball_solid_angle,
                                     mirrorball_to_world, pixel_to_disc)
from usdibl.probe.resample import DEFAULT_MASK_POLAR_DEG
from usdibl.spatial.geometry import SurfaceMesh, rectangle_mesh
from usdibl.spatial.light import AreaLight
from usdibl.spatial.radiance_samples import RIM_INSET_PX, RadianceSamples
from usdibl.spatial.reproject import build_atlas, reproject
from usdibl_samples.render import render_mirrorball

REFLECTANCE = 0.6
_LUM = np.array([0.2126, 0.7152, 0.0722])


@pytest.mark.parametrize("polar_deg", [0.0, 90.0, 140.0, 150.0, 158.0])
def test_pixel_sides_are_the_steps_to_the_neighbouring_pixels(polar_deg):
    """At 256 px (radius 120 px), the angle to the next pixel along the radius and around it equals
    the long and short side within 1.5 % (the angles between its opposite edges: a finite pixel), the product is the pixel's
    solid angle exactly, and the long side is 1 / cos(theta / 2) sqrt(solid angle) (3.9 at 150)."""
    radius = 120.0
    r = math.sin(math.radians(polar_deg) / 2.0)
    x, y = np.array([r]), np.array([0.0])
    p = 1.0 / radius
    long_, short = mirrorball_pixel_sides(x, y, p)
    def step(a, b):  # the angle between the directions at a pixel's two opposite edges
        return math.acos(float(np.clip(mirrorball_to_world(*a)[0] @ mirrorball_to_world(*b)[0], -1.0, 1.0)))

    step_r = step((x - p / 2, y), (x + p / 2, y))
    step_t = step((x, y - p / 2), (x, y + p / 2))
    assert long_[0] == pytest.approx(step_r, rel=0.015)
    assert short[0] == pytest.approx(step_t, rel=0.015)
    assert long_[0] * short[0] == pytest.approx(float(mirrorball_solid_angle(x, y, p * p)[0]), rel=1e-9)
    assert long_[0] / math.sqrt(4 * p * p) == pytest.approx(1.0 / math.cos(math.radians(polar_deg) / 2), rel=1e-9)


def test_perspective_pixel_sides_multiply_to_the_solid_angle():
    x = np.array([0.0, 0.5, 0.9, 0.97])
    long_, short = mirrorball_pixel_sides(x, 0 * x, 0.01, distance_over_radius=5.0)
    assert np.allclose(long_ * short, mirrorball_solid_angle(x, 0 * x, 1e-4, 5.0), rtol=1e-4)
    assert np.all(long_ >= short) and long_[-1] > 2.5 * short[-1]


class _LampAndWall:
    """A uniform ball lamp (centre, radius, radiance) in front of a uniform 1-nit background."""

    def __init__(self, centre, radius, lum):
        self.c, self.r, self.lum = np.asarray(centre, float), radius, lum

    def radiance(self, o, d):
        w = self.c - o
        t = np.einsum("ij,ij->i", w, d)
        hit = (t > 0) & (np.einsum("ij,ij->i", w, w) - t * t <= self.r ** 2)
        return np.where(hit[:, None], self.lum, 1.0) * np.ones((1, 3))


def _samples(lamp, res=256):
    """Six positions seeing the lamp 150 - 156 degrees from the camera axis (world +Z), as the stage
    reads their pixels (``radiance_samples``: the 1.5-pixel rim inset and the 160-degree mask)."""
    radius, centre = 0.46875 * res, (0.5 * res, 0.5 * res)
    rr, cc = np.mgrid[0:res, 0:res]
    x, y = pixel_to_disc(cc, rr, centre, radius)
    lim = 1.0 - RIM_INSET_PX / radius
    k = x * x + y * y <= lim * lim
    x, y, rr, cc = x[k], y[k], rr[k], cc[k]
    d = mirrorball_to_world(x, y)
    keep = d[:, 2] >= math.cos(math.radians(DEFAULT_MASK_POLAR_DEG))
    x, y, rr, cc, d = x[keep], y[keep], rr[keep], cc[keep], d[keep]
    sa = mirrorball_solid_angle(x, y, 1.0 / radius ** 2)
    foot = mirrorball_pixel_sides(x, y, 1.0 / radius)[0]
    parts = []
    for i, pol in enumerate([150.0, 151.0, 152.5, 153.5, 155.0, 156.0]):
        az = 2.0 * math.pi * i / 6 + 0.3
        dz = 4.7
        lateral = dz * math.tan(math.radians(180.0 - pol))
        pos = lamp.c + np.array([lateral * math.cos(az), lateral * math.sin(az), dz])
        m = np.eye(4)
        m[:3, 3] = pos
        img = render_mirrorball(lamp, m, res, centre, radius, radius_m=0.05, reflectance=REFLECTANCE, supersample=4)
        o = mirrorball_origins(x, y, 0.05) + pos
        parts.append((o, d, img[rr, cc] / REFLECTANCE, sa, np.full(len(o), i, np.int32), foot))
    cat = [np.concatenate([p[j] for p in parts]) for j in range(6)]
    return RadianceSamples(*cat[:5], footprint=cat[5].astype(np.float32))


@pytest.fixture(scope="module")
def rim_lamp():
    lamp = _LampAndWall([0.0, 0.0, -2.7], 0.17, 1800.0)
    pts, tri = rectangle_mesh([-1.5, -1.5, -3.0], [3.0, 0, 0], [0, 3.0, 0])
    atlas = build_atlas(SurfaceMesh("wall", pts, tri, "room"), 0.04)
    m = np.eye(4)
    m[:3, 3] = lamp.c
    light = AreaLight(shape="sphere", name="L", world_from_light=m, width=0.34, height=0.34, radius=0.17,
                      radiance=np.full(3, 1800.0, np.float32))
    return lamp, atlas, light, _samples(lamp)


def _wall_excess(rep, atlas):
    """The wall's luminance flux over its 1 nit (nits x m^2) and its brightest texel."""
    y = rep.textures[0].radiance[atlas.chart].astype(np.float64) @ _LUM
    return float(np.sum(np.maximum(y - 1.0, 0.0)) * 0.04 ** 2), float(y.max())


def test_a_lamp_at_the_rim_paints_no_halo_on_the_wall(rim_lamp):
    """With each pixel's long side the halo test drops the lamp's edge pixels: the wall keeps its
    1 nit (brightest texel under 1.5; measured 1.0, no excess; 418 samples dropped as halo) where
    with sqrt(solid angle) the lamp's rim pixels paint it (57 dropped; brightest texel 563 nits and,
    spread by the fill over the wall the views hardly see, 59 nit m^2 over its 1 nit: 36 % of the
    lamp's own L x projected area, 163: a second lamp on the wall that a renderer adds to the light)."""
    lamp, atlas, light, s = rim_lamp
    assert np.all(s.footprint_solid_angle >= s.solid_angle)
    new = reproject([atlas], [light], s.origins, s.dirs, s.radiance, s.frame, solid_angle=s.footprint_solid_angle)
    old = reproject([atlas], [light], s.origins, s.dirs, s.radiance, s.frame, solid_angle=s.solid_angle)
    ex_new, top_new = _wall_excess(new, atlas)
    ex_old, top_old = _wall_excess(old, atlas)
    lamp_flux = 1800.0 * math.pi * 0.17 ** 2  # L x projected area (nit m^2)
    assert top_new < 1.5 and ex_new < 0.01 * lamp_flux
    assert top_old > 50.0 and ex_old > 0.03 * lamp_flux  # the failure the footprint fixes
    assert new.light_stats[0]["samples"] > 40  # the lamp's own pixels go to the light (measured 69)
