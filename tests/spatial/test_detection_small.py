"""Ray-convergence seeds (light_extraction.ray_seeds): a lamp about two voxels across, whose voxels
are not photo-consistent, is seeded where the capture positions' bright rays meet, and fitted
within the family's match tolerances; a glossy floor's highlight of the same contrast (bright from
one position at each point) and the cones are not seeded."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.evaluation.family import match_lights
from usdibl.spatial.focal_volume import GridSpec, build_focal_volume
from usdibl.spatial.light_extraction.crop import min_consistency
from usdibl.spatial.lights import LightSettings, extract_lights, voxel_consistency, voxel_luminance
from usdibl.spatial.radiance_samples import RadianceSamples

LUM = np.array([0.2126, 0.7152, 0.0722])
ROOM = (np.array([-3.0, 0.0, -3.0]), np.array([3.0, 3.0, 3.0]))
WIDTH = 128                      # lat-long pixels: 2.8 degrees
LAMP_C = np.array([1.2, 2.45, 0.9])
LAMP_R = 0.1                     # a 20 cm ball 1.5 - 2.4 m from the probes: 2 voxels, 2.5 - 4 pixels
LAMP_Y = 300.0                   # nits, 300 x the walls
WALL_Y = 1.0


def _probes() -> np.ndarray:
    g = np.array([-0.5, 0.0, 0.5])
    return np.array([[x, 1.2 + y, z] for x in g for y in g for z in g])


def _ball(o, d, c, r):
    """Whether the rays hit the ball (c, r) in front of them."""
    w = c - o
    t = np.einsum("ij,ij->i", w, d)
    return (t > 0) & (np.einsum("ij,ij->i", w, w) - t * t <= r * r)


def _capture(highlight: bool):
    """27 lat-longs (2 x 2 supersampled): walls of 1 nit and either the ball lamp or, instead, a
    glossy floor's mirror image of a lamp (300 nits where the reflected ray meets the ball's
    mirror image below the floor: each position sees it at another point of the floor)."""
    from usdibl.probe.latlong import latlong_directions

    probes = _probes()
    h = WIDTH // 2
    d_c = latlong_directions(WIDTH, h, np.float64).reshape(-1, 3)
    sub = np.stack([latlong_directions(2 * WIDTH, 2 * h, np.float64)[i::2, j::2].reshape(-1, 3)
                    for i in (0, 1) for j in (0, 1)])                       # (4, W h, 3)
    mirror = LAMP_C * np.array([1.0, -1.0, 1.0])
    o_all, d_all, y_all, f_all = [], [], [], []
    for k, p in enumerate(probes):
        y = np.zeros(d_c.shape[0])
        for s in sub:
            o = np.repeat(p[None], s.shape[0], 0)
            if highlight:
                hit = _ball(o, s, mirror, 2 * LAMP_R) & (s[:, 1] < 0)
            else:
                hit = _ball(o, s, LAMP_C, LAMP_R)
            y += np.where(hit, LAMP_Y, WALL_Y) / 4.0
        o_all.append(np.repeat(p[None], d_c.shape[0], 0))
        d_all.append(d_c)
        y_all.append(y)
        f_all.append(np.full(d_c.shape[0], k))
    lat = np.arcsin(np.clip(d_c[:, 1], -1, 1))
    sa = np.cos(lat) * (2 * math.pi / WIDTH) * (math.pi / h)
    y = np.concatenate(y_all)
    rgb = np.repeat(y[:, None], 3, 1)
    return RadianceSamples(np.concatenate(o_all), np.concatenate(d_all).astype(np.float32),
                           rgb.astype(np.float32), np.tile(sa, len(probes)).astype(np.float32),
                           np.concatenate(f_all).astype(np.int32))


@pytest.fixture(scope="module")
def lamp():
    s = _capture(highlight=False)
    grid = GridSpec.from_bounds(tuple(ROOM[0]), tuple(ROOM[1]), 0.1)
    vol = build_focal_volume(s.origins, s.dirs, s.radiance, grid, threads=2)
    return s, vol, extract_lights(vol, s, LightSettings(room_bounds=(tuple(ROOM[0]), tuple(ROOM[1]))))


def test_small_lamp_is_not_photo_consistent_but_is_ray_seeded(lamp):
    s, vol, ex = lamp
    # the class: no voxel near the lamp passes the photo-consistency a seed needed until now
    y, q = voxel_luminance(vol), voxel_consistency(vol)
    near = np.linalg.norm(vol.grid.centres(vol.ijk) - LAMP_C, axis=1) < 2 * LAMP_R
    assert y[near].max() > ex.threshold                     # bright: its voxels' mean is above tau
    assert q[near & (y >= ex.threshold)].max() < min_consistency(0.25)
    assert ex.stats["ray_seeds"] >= 1
    assert len(ex.lights) == 1
    light = ex.lights[0]
    assert "ray-seed" in light.flags
    assert "ray convergence" in light.custom["threshold_provenance"]
    truth = [{"name": "ball", "shape": "sphere", "centre": LAMP_C.tolist(), "normal": [0.0, -1.0, 0.0],
              "area": 4 * math.pi * LAMP_R ** 2, "luminance": LAMP_Y, "energy_share": 1.0}]
    got = [{"name": "Light_1", "shape": light.shape, "centre": light.centre.tolist(),
            "normal": light.emission_direction.tolist(), "area": float(light.area),
            "luminance": float(np.asarray(light.radiance) @ LUM),
            "power": float(np.asarray(light.radiance) @ LUM * light.area)}]
    m = match_lights(truth, got)
    assert m["recall"] == 1.0 and m["unmatched_power_share"] == 0.0, m["per_light"]
    assert np.linalg.norm(light.centre - LAMP_C) < 0.03


def test_glossy_highlight_of_the_same_contrast_is_not_seeded():
    s = _capture(highlight=True)
    grid = GridSpec.from_bounds(tuple(ROOM[0]), tuple(ROOM[1]), 0.1)
    vol = build_focal_volume(s.origins, s.dirs, s.radiance, grid, threads=2)
    ex = extract_lights(vol, s, LightSettings(room_bounds=(tuple(ROOM[0]), tuple(ROOM[1]))))
    # the highlight is as bright as the lamp, and as bright in the volume, but each position sees
    # it at another point of the floor: no two positions' bright rays meet on it
    assert float(s.radiance[:, 1].max()) > 0.9 * LAMP_Y
    assert voxel_luminance(vol).max() > ex.threshold
    assert ex.stats["ray_seeds"] == 0
    assert ex.lights == ()


def _sphere(centre, radius):
    from usdibl.spatial.light import AreaLight

    m = np.eye(4)
    m[:3, 3] = centre
    return AreaLight(shape="sphere", world_from_light=m, width=2 * radius, height=2 * radius, radius=radius,
                     radiance=np.full(3, 10.0), texture=np.full((1, 1, 3), 10.0, np.float32), energy_share=0.5)


def test_ball_across_a_fitted_wall_is_the_disk_on_it_not_dropped():
    """Family seed 17 through the stage (quick sizes): the head-on wall disk (r 0.635 m, its wall at
    x = 4.32) fitted as a ball of r 0.62 m centred at x = 4.408, the wall fitted at x = 4.278: 13
    cm beyond the fitted face, more than the 10 cm tolerance, so it was dropped as outside the
    room. Its front half is in the room: it is the disk on the fitted wall. A small ball as far
    out, or one beyond two faces (a corner), is still dropped."""
    from usdibl.spatial.light_extraction.room import lights_inside_room

    lo, hi = [-4.415, -0.014, -2.015], [4.278, 2.735, 1.960]        # seed 17's fitted box
    wall = _sphere([4.408, 1.691, 0.107], 0.62)
    small = _sphere([4.408, 1.2, -1.0], 0.2)                        # 13 cm beyond: more than r / 2
    corner = _sphere([4.40, 2.86, 0.0], 0.62)                       # beyond the wall and the ceiling
    kept, lines = lights_inside_room([wall, small, corner], np.eye(3), lo, hi)
    assert len(kept) == 1 and sum("dropped" in s for s in lines) == 2
    disk = kept[0]
    assert disk.shape == "disk" and "ball_on_face" in disk.flags
    assert np.allclose(disk.emission_direction, [-1.0, 0.0, 0.0])
    truth = np.array([4.3179, 1.6966, 0.1055])                        # the true disk (room_spec(17))
    assert np.linalg.norm(disk.centre - truth) < 0.05                 # the match's 5 cm (4.2 cm: the wall's fit)
    assert abs(disk.area / (math.pi * 0.6326 ** 2) - 1) < 0.25        # area within 25 % (-4 %)


def test_unresolved_lamps_radiance_from_its_pixels_flux():
    """A 10 cm ball 1.3 - 2.3 m from 27 lat-longs of 64 px (1.4 - 2.6 px): the pixels that see
    it cover it in part, so their mean is far below its radiance; the flux they carry, over the
    ball's projected area, gives it back (the light then sends each position the power it saw)."""
    from usdibl.spatial.light_extraction.flux import flux_radiance
    from usdibl.spatial.light_extraction.rays import SampleSet

    global WIDTH
    keep = WIDTH
    WIDTH = 64
    try:
        s = _capture(highlight=False)
    finally:
        WIDTH = keep
    smp = SampleSet(s, LUM)
    # the capture's ball is LAMP_R = 10 cm; at 64 px a pixel spans 5.6 degrees
    hit = smp.near(LAMP_C, LAMP_R)
    assert hit.y.mean() < 0.75 * LAMP_Y                       # the pixels' mean: partly covered (0.68)
    got = flux_radiance(smp, "sphere", LAMP_C, np.array([0.0, -1.0, 0.0]), 2 * LAMP_R, 2 * LAMP_R, LAMP_R,
                        0.5 * LAMP_Y * 0.1)
    assert got is not None
    assert abs(float(got @ LUM) / LAMP_Y - 1) < 0.1           # measured within a few percent


def test_unresolved_wall_lamp_tilted_32_degrees_is_put_on_its_wall():
    """Family seed 23's 16 x 10 cm wall lamp (2.1 px at 96 px) came out 32 degrees off its wall,
    its centre 3 mm from it: flagged unresolved, its facing is not fixed by the rays, so it is put
    on the wall (``UNRESOLVED_SNAP_DEG``); a resolved panel so tilted keeps its tilt (15 degrees)."""
    from usdibl.spatial.light import AreaLight
    from usdibl.spatial.light_extraction.room import lights_inside_room

    def lamp(unsure):
        t = math.radians(32.0)
        n = np.array([math.cos(t), math.sin(t), 0.0])              # emission: into the room (+x), tilted
        ex = np.array([0.0, 0.0, 1.0])
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ex, np.cross(-n, ex), -n, [-3.295, 2.48, 1.21]
        return AreaLight(shape="rect", world_from_light=m, width=0.166, height=0.126,
                         radius=0.5 * math.hypot(0.166, 0.126), radiance=np.full(3, 100.0),
                         texture=np.full((2, 2, 3), 100.0, np.float32),
                         custom={"unsure": ["unresolved"]} if unsure else {})
    lo, hi = [-3.2976, 0.0, -3.81], [3.2976, 3.42, 3.81]
    (on,), _ = lights_inside_room([lamp(True)], np.eye(3), lo, hi)
    (kept,), _ = lights_inside_room([lamp(False)], np.eye(3), lo, hi)
    assert "on_face" in on.flags and np.allclose(on.emission_direction, [1.0, 0.0, 0.0])
    assert abs(on.centre[0] - (-3.2976 + 0.002)) < 1e-9
    assert "on_face" not in kept.flags and kept.emission_direction[0] < 0.9
