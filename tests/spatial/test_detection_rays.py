"""Ray convergence (local light vs parallel sun rays), the focal reach from where bright rays
meet, lights outside the room, fragments joined, and the ball-or-disk preference."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.spatial.focal.grid import bounds_from_rays
from usdibl.spatial.focal.reach import room_reach
from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_extraction.converge import convergence
from usdibl.spatial.light_extraction.merge import merge_fragments
from usdibl.spatial.light_extraction.room import outside_room
from usdibl.spatial.light_extraction.shape import prefer_sphere

LUM = np.array([0.2126, 0.7152, 0.0722])


def grid(spacing: float = 0.75) -> np.ndarray:
    g = (np.arange(3) - 1) * spacing
    return np.stack(np.meshgrid(g, g + 1.5, g, indexing="ij"), -1).reshape(-1, 3)


def rays_to_disk(probes, centre, radius, n_per, rng):
    """Rays from every probe to uniform points of a horizontal disk."""
    o, d = [], []
    for p in probes:
        r = radius * np.sqrt(rng.uniform(size=n_per))
        a = rng.uniform(0, 2 * np.pi, n_per)
        tgt = centre + np.stack([r * np.cos(a), np.zeros(n_per), r * np.sin(a)], 1)
        v = tgt - p
        o.append(np.repeat(p[None], n_per, 0))
        d.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    return np.concatenate(o), np.concatenate(d)


@pytest.mark.parametrize("dist", [1.0, 3.0, 6.0])
def test_rays_of_a_local_light_converge(dist):
    rng = np.random.default_rng(1)
    c = np.array([0.4, 1.5 + dist, -0.3])
    o, d = rays_to_disk(grid(), c, 0.2, 200, rng)
    conv = convergence(o, d, c)
    assert conv["converges"] and 0.6 < conv["ratio"] < 1.2
    assert conv["convergence_m"] == pytest.approx(np.linalg.norm(c - o.mean(0)), rel=0.4)


def test_parallel_rays_do_not_converge():
    rng = np.random.default_rng(2)
    sun = np.array([0.5, 0.7, 0.2]) / np.linalg.norm([0.5, 0.7, 0.2])
    o = np.repeat(grid(), 100, 0)
    jitter = np.radians(0.75) * rng.normal(size=(len(o), 3))        # the family's 1.5 degree disc
    d = sun + jitter
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    conv = convergence(o, d, o.mean(0) + 2.0 * sun)                   # fitted anywhere along the bundle
    assert not conv["converges"] and abs(conv["ratio"]) < 0.1


def test_one_view_is_undetermined_and_kept():
    o = np.zeros((50, 3))
    d = np.tile([0.0, 1.0, 0.0], (50, 1))
    assert convergence(o, d, [0, 2, 0])["converges"] is True


def test_reach_holds_a_light_beyond_3m_and_ignores_the_sun():
    rng = np.random.default_rng(3)
    probes = grid()
    light = np.array([3.0, 1.5 + 5.5, 2.0])                           # 6.6 m from the grid centre
    o_l, d_l = rays_to_disk(probes, light, 0.3, 60, rng)
    o_b = np.repeat(probes, 400, 0)
    d_b = rng.normal(size=(len(o_b), 3))
    d_b /= np.linalg.norm(d_b, axis=1, keepdims=True)
    sun = np.array([-0.6, 0.5, 0.62]) / np.linalg.norm([-0.6, 0.5, 0.62])
    o_s = np.repeat(probes, 60, 0)
    d_s = np.tile(sun, (len(o_s), 1))
    o = np.concatenate([o_b, o_l, o_s])
    d = np.concatenate([d_b, d_l, d_s])
    y = np.concatenate([10 ** rng.normal(0, 0.15, len(o_b)), np.full(len(o_l), 500.0), np.full(len(o_s), 5e4)])
    sa = np.full(len(o), 1e-3)
    r = room_reach(o, d, y, sa)
    lo, hi = (np.asarray(b) for b in r.bounds)
    assert np.all(light + 0.3 >= lo) and np.all(light - 0.3 <= hi)
    base_lo, base_hi = bounds_from_rays(o, d, max_distance=3.0)
    assert np.all(lo <= base_lo + 1e-9) and np.all(hi >= base_hi - 1e-9)
    # the sun's rays meet nowhere: the grid does not follow them out to the cap
    far = o.mean(0) + 10.0 * sun
    assert not np.all((far >= lo) & (far <= hi))
    # nothing bright: the old 3 m reach
    r0 = room_reach(o_b, d_b, y[:len(o_b)], sa[:len(o_b)])
    assert np.allclose(r0.bounds[0], bounds_from_rays(o_b, d_b, max_distance=3.0)[0])


def rect(centre, w, h, rad, n=(0.0, -1.0, 0.0), tex=(4, 4), share=0.1, seed=(0, 0, 0)):
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = (1, 0, 0), (0, 0, 1), -np.asarray(n), centre
    t = np.full(tex + (3,), rad, np.float32)
    return AreaLight(shape="rect", world_from_light=m, width=w, height=h, radius=0.5 * math.hypot(w, h),
                     radiance=np.full(3, rad), texture=t, energy_share=share, sample_count=100, seed=seed)


def test_fragments_of_one_panel_are_one_light():
    a = rect([0.0, 3.0, 0.0], 0.6, 0.8, 100.0, share=0.3)
    b = rect([0.62, 3.01, 0.05], 0.6, 0.7, 110.0, share=0.2, seed=(1, 1, 1))   # 2 cm gap, 1 cm lower
    c = rect([3.0, 3.0, 0.0], 0.5, 0.5, 100.0, share=0.1)                        # another lamp
    lights, joined = merge_fragments([a, b, c], h=0.05, weights=LUM, max_res=64)
    assert joined == 1 and len(lights) == 2
    m = max(lights, key=lambda x: x.area)
    assert m.width == pytest.approx(1.22, abs=1e-6) and m.height == pytest.approx(0.8, abs=1e-6)
    assert m.centre[0] == pytest.approx(0.31, abs=1e-6)
    assert m.energy_share == pytest.approx(0.5) and "merged" in m.flags and len(m.merged_seeds) == 1
    assert np.all(np.isin(np.unique(np.asarray(m.texture)[..., 0]), [100.0, 110.0]))


def test_not_fragments_stay_apart():
    a = rect([0.0, 3.0, 0.0], 0.6, 0.6, 100.0)
    tilted = rect([0.61, 3.0, 0.0], 0.6, 0.6, 100.0, n=(0.0, -0.9, 0.43589))    # 26 degrees off
    brighter = rect([-0.61, 3.0, 0.0], 0.6, 0.6, 200.0)
    far = rect([0.0, 3.0, 1.0], 0.6, 0.6, 100.0)                                  # 40 cm gap
    assert merge_fragments([a, tilted, brighter, far], 0.05, LUM, 64)[1] == 0


def test_outside_room_and_sphere_preference():
    a = rect([0.0, 3.5, 0.0], 0.5, 0.5, 100.0)
    assert outside_room(a, ((-2, 0, -2), (2, 3, 2))) == pytest.approx(0.5)
    assert outside_room(a, ((-2, 0, -2), (2, 4, 2))) == 0.0 and outside_room(a, None) == 0.0
    assert prefer_sphere("disk", {"disk": 0.02, "sphere": 0.05}, facing_deg=5.0) == "sphere"
    assert prefer_sphere("disk", {"disk": 0.02, "sphere": 0.2}, facing_deg=5.0) == "disk"
    assert prefer_sphere("disk", {"disk": 0.02, "sphere": 0.03}, facing_deg=40.0) == "disk"
    assert prefer_sphere("rect", {"rect": 0.02, "sphere": 0.02}, facing_deg=0.0) == "rect"


def test_lights_inside_the_reconstructed_room():
    from usdibl.spatial.light_extraction.room import lights_inside_room

    inside = rect([0.0, 2.9, 0.0], 0.5, 0.5, 100.0)
    above = rect([0.0, 3.5, 0.0], 0.5, 0.5, 100.0)                 # 0.5 m above a 3 m ceiling
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])   # room axes turned 90 degrees
    kept, dropped = lights_inside_room([inside, above], rot, [-2, 0, -2], [2, 3, 2])
    assert kept == [inside] and len(dropped) == 1 and "0.50 m outside" in dropped[0]
    assert lights_inside_room([above], np.eye(3), None, None)[0] == [above]


def test_a_light_behind_the_fitted_ceiling_is_moved_just_inside():
    """A flush panel fitted 5 cm above the reconstructed ceiling (within the tolerance) is kept
    and moved 2 mm below it, so the ceiling mesh does not hide it; one well inside stays put."""
    from usdibl.spatial.light_extraction.room import SNAP_INSET_M, lights_inside_room

    behind = rect([0.3, 3.05, -0.2], 0.6, 0.6, 100.0)
    inside = rect([0.0, 2.5, 0.0], 0.5, 0.5, 100.0)
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])   # room axes turned 90 degrees
    kept, lines = lights_inside_room([behind, inside], rot, [-2, 0, -2], [2, 3, 2])
    assert len(kept) == 2 and kept[1] is inside
    assert np.allclose(kept[0].centre, [0.3, 3.0 - SNAP_INSET_M, -0.2], atol=1e-12)
    assert np.allclose(kept[0].normal, behind.normal) and "moved_inside_room" in kept[0].flags
    assert len(lines) == 1 and "moved 5.2 cm inside" in lines[0]


def _ball_rays(centre, radius, origins, n_dir=400, seed=0):
    """Rays from each origin over a cone 3 x the ball's angular radius: bright where they hit it."""
    from usdibl.spatial.light_extraction.rays import RaySet

    rng = np.random.default_rng(seed)
    o_all, d_all, g_all = [], [], []
    for k, o in enumerate(np.asarray(origins, float)):
        axis = np.asarray(centre) - o
        dist = np.linalg.norm(axis)
        axis /= dist
        half = 3.0 * math.asin(radius / dist)
        u = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        a = half * np.sqrt(rng.uniform(0, 1, n_dir))
        phi = rng.uniform(0, 2 * np.pi, n_dir)
        d = (np.cos(a)[:, None] * axis + np.sin(a)[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))
        o_all.append(np.repeat(o[None], n_dir, 0))
        d_all.append(d)
        g_all.append(np.full(n_dir, k))
    o, d, g = np.concatenate(o_all), np.concatenate(d_all), np.concatenate(g_all)
    w = np.asarray(centre) - o
    miss = np.linalg.norm(w - np.sum(w * d, axis=1, keepdims=True) * d, axis=1)
    y = np.where(miss <= radius, 100.0, 1.0)
    rays = RaySet(np.arange(len(y)), o, d, y, np.repeat(y[:, None], 3, 1), np.full(len(y), 1e-4))
    return rays, y > 50.0, g


def test_ball_centre_is_triangulated_not_pulled_to_the_probes():
    """A 15 cm ball 3.2 m from a 2 x 2 x 2 grid of 1 m: the point nearest to every bright ray
    lies towards the probes (each probe's fan of rays meets at its origin), and a radius measured
    from there is too small; one line per probe along its bright rays' mean direction meets at
    the centre."""
    from usdibl.spatial.light_extraction.shape import sphere_fit_rays

    centre, r = np.array([2.0, 2.8, 2.0]), 0.15
    grid = [(x, y, z) for x in (-0.5, 0.5) for y in (1.0, 2.0) for z in (-0.5, 0.5)]
    rays, bright, g = _ball_rays(centre, r, grid)
    c_lsq, _, e_lsq = sphere_fit_rays(rays, bright)
    c_tri, r_tri, e_tri = sphere_fit_rays(rays, bright, g)
    assert np.linalg.norm(c_tri - centre) < 0.02          # measured 1.2 cm (48 bright rays a probe)
    assert abs(r_tri ** 2 / r ** 2 - 1) < 0.1             # area within 10 % (measured 5 %)
    assert np.linalg.norm(c_lsq - centre) > 0.05          # the old centre: 6.1 cm towards the probes
    assert e_tri < 0.5 * e_lsq                            # misclassified rays 15 against 38
