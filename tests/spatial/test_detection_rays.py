"""Ray convergence (local light vs parallel sun rays), the focal reach from where bright rays
meet, lights outside the room, fragments joined, and the ball-or-disk preference."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from usdibl.errors import VolumeError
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


@pytest.mark.parametrize("rounds, inside", [(1, False), (None, True)])
def test_reach_holds_a_small_lamp_behind_large_ones(monkeypatch, rounds, inside):
    """Family seed 20's class: three large panels own almost every bright ray, a small ball
    4 m away has 0.3 % of them; one pairing round sees a handful of its rays and leaves it out of
    the grid, the later rounds (over the rays no dense cell explains) take it in."""
    from usdibl.spatial.focal import reach

    if rounds is not None:
        monkeypatch.setattr(reach, "PAIR_ROUNDS", rounds)
    rng = np.random.default_rng(20)
    probes = grid()
    parts = [rays_to_disk(probes, np.array(c), 0.7, 1100, rng) for c in ([-1.5, 3.0, 0.0], [0.0, 3.0, 1.5],
                                                                          [1.0, 3.0, -1.5])]
    ball = np.array([4.2, 2.2, 0.5])
    parts.append(rays_to_disk(probes, ball, 0.08, 10, rng))            # 0.3 % of the bright rays
    o = np.concatenate([p[0] for p in parts])
    d = np.concatenate([p[1] for p in parts])
    o_b = np.repeat(probes, 2000, 0)                                   # dim walls all around
    d_b = rng.normal(size=(len(o_b), 3))
    d_b /= np.linalg.norm(d_b, axis=1, keepdims=True)
    y = np.concatenate([np.full(len(o), 800.0), 10 ** rng.normal(0, 0.15, len(o_b))])
    r = room_reach(np.concatenate([o, o_b]), np.concatenate([d, d_b]), y, np.full(len(y), 1e-3))
    lo, hi = (np.asarray(b) for b in r.bounds)
    assert bool(np.all(ball >= lo) and np.all(ball <= hi)) is inside
    if inside:   # the rounds are recorded, and the later ones found the ball only
        rounds_seen = r.statistics["rounds"]
        assert len(rounds_seen) >= 2 and rounds_seen[1]["rays"] < 0.1 * rounds_seen[0]["rays"]
        assert hi[0] < ball[0] + reach.MARGIN_M + 0.2


@pytest.mark.parametrize("min_positions, crossing_inside", [(1, True), (None, False)])
def test_reach_ignores_where_two_positions_rays_cross(monkeypatch, min_positions, crossing_inside):
    """Tenth session, family seeds 11 and 16: after the first round the rays left over (a light's
    edges, a window's) from two capture positions crossed metres outside the room, and the grid
    grew to hold them. A cluster needs the rays of MIN_POSITIONS positions; a real lamp seen from
    every position still extends the grid, and frames group the rays as origins do."""
    from usdibl.spatial.focal import reach

    if min_positions is not None:
        monkeypatch.setattr(reach, "MIN_POSITIONS", min_positions)
    rng = np.random.default_rng(11)
    probes = grid()
    lamp = np.array([0.3, 5.0, -0.4])                                  # 3.5 m above the grid: beyond base_m
    o_l, d_l = rays_to_disk(probes, lamp, 0.25, 60, rng)
    crossing = np.array([0.5, 1.5, 7.5])                               # behind a wall, 7.5 m away
    o_c, d_c = rays_to_disk(probes[[4, 22]], crossing, 0.15, 150, rng)  # two positions only
    o_b = np.repeat(probes, 800, 0)
    d_b = rng.normal(size=(len(o_b), 3))
    d_b /= np.linalg.norm(d_b, axis=1, keepdims=True)
    o = np.concatenate([o_l, o_c, o_b])
    d = np.concatenate([d_l, d_c, d_b])
    y = np.concatenate([np.full(len(o_l) + len(o_c), 600.0), 10 ** rng.normal(0, 0.15, len(o_b))])
    frames = np.unique(np.round(o, 4), axis=0, return_inverse=True)[1].reshape(-1) + 100
    for kw in ({}, {"frames": frames}):
        r = room_reach(o, d, y, np.full(len(y), 1e-3), **kw)
        lo, hi = (np.asarray(b) for b in r.bounds)
        assert np.all(lamp + 0.25 <= hi) and np.all(lamp - 0.25 >= lo)
        assert bool(np.all(crossing >= lo) and np.all(crossing <= hi)) is crossing_inside
        if not crossing_inside:
            assert hi[2] < 3.0 + 0.75 + 1e-6                           # the 3 m base reach, no more
            assert sum(rnd.get("clusters_dropped", 0) for rnd in r.statistics["rounds"]) >= 1
    with pytest.raises(VolumeError, match="frames has 3 entries"):
        room_reach(o, d, y, np.full(len(y), 1e-3), frames=[1, 2, 3])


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


def _ball(centre, radius):
    m = np.eye(4)
    m[:3, 3] = centre
    return AreaLight(shape="sphere", world_from_light=m, width=2 * radius, height=2 * radius, radius=radius,
                     radiance=np.full(3, 10.0), texture=np.full((1, 1, 3), 10.0, np.float32), energy_share=0.5,
                     custom={"unsure": ["sphere_or_disk"], "unsure_reason": "disk and sphere explain its rays alike"})


def test_a_ball_centred_on_a_wall_is_a_disk_on_it():
    """Family seed 17's 1.26 m^2 wall disk, seen head-on from 3.6 m, was fitted as a ball of
    radius 0.6 m whose centre lay 1.3 cm from its wall (the views meet at the disk's centre): such
    a ball would cut the wall, so it is the disk of that radius on the wall, facing into the room.
    A ball hung clear of the faces (the family's are 1.39 radii or more away) stays a ball."""
    from usdibl.spatial.light_extraction.room import BALL_FACE_RATIO, lights_inside_room

    on_wall = _ball([4.317, 1.69, 0.1], 0.6)              # the wall at x = 4.33
    hung = _ball([3.5, 2.0, 1.5], 0.2)                    # 0.83 m from the wall, 0.5 m from the ceiling
    kept, lines = lights_inside_room([on_wall, hung], np.eye(3), [-4.33, 0, -3], [4.33, 3, 3])
    disk, ball = kept
    assert ball is hung and len(lines) == 1 and "a disk on a room face" in lines[0]
    assert disk.shape == "disk" and "ball_on_face" in disk.flags
    assert np.allclose(disk.emission_direction, [-1.0, 0.0, 0.0])
    assert np.allclose(disk.centre, [4.33 - 0.002, 1.69, 0.1], atol=1e-9)
    assert disk.area == pytest.approx(math.pi * 0.36)     # its radius kept: pi r^2 (was 4 pi r^2)
    assert np.linalg.det(np.asarray(disk.world_from_light)[:3, :3]) == pytest.approx(1.0)
    assert "unsure" not in disk.custom and "shape_from_room" in disk.custom
    # at the threshold: a ball half its radius from a face stays a ball
    edge = _ball([0.0, 3.0 - BALL_FACE_RATIO * 0.2 - 1e-6, 0.0], 0.2)
    assert lights_inside_room([edge], np.eye(3), [-4.33, 0, -3], [4.33, 3, 3])[0][0].shape == "sphere"


def _tilted_rect(centre, tilt_deg, turn_deg, depth):
    t, q = math.radians(tilt_deg), math.radians(turn_deg)
    n = np.array([0.0, -math.cos(t), math.sin(t)])        # emission: down, tilted about x
    ex = np.array([math.cos(q), 0.0, math.sin(q)])
    ex = ex - (ex @ n) * n
    ex /= np.linalg.norm(ex)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ex, np.cross(-n, ex), -n, centre
    return AreaLight(shape="rect", world_from_light=m, width=0.6, height=0.3, radius=0.5 * math.hypot(0.6, 0.3),
                     radiance=np.full(3, 100.0), texture=np.full((4, 4, 3), 100.0, np.float32),
                     stats={"view_depth_m": depth})


def test_a_tilted_panel_at_the_ceiling_is_put_on_it():
    """The take room's accent (usdibl_samples.lit_room_video, 128 x 64 lat-longs) came out 1.5 cm
    below its ceiling and tilted 11 degrees: within FACE_SNAP_M and FACE_SNAP_DEG of the ceiling it
    is put on it (2 mm below), facing straight down with its edges along the room's axes, and its
    extent grows with the views' distance from its plane (1.5 m -> 1.513 m). A panel hanging 5 cm
    below the ceiling, or one tilted 30 degrees, is left as fitted."""
    from usdibl.spatial.light_extraction.room import SNAP_INSET_M, lights_inside_room

    flush = _tilted_rect([-1.5, 2.985, 1.25], 11.0, 5.0, depth=1.5)
    hanging = _tilted_rect([0.0, 2.95, 0.0], 11.0, 5.0, depth=1.5)
    steep = _tilted_rect([1.0, 2.99, -1.0], 30.0, 0.0, depth=1.5)
    kept, lines = lights_inside_room([flush, hanging, steep], np.eye(3), [-2, 0, -2], [2, 3, 2])
    on, k_hang, k_steep = kept
    assert k_hang is hanging and k_steep is steep and len(lines) == 1 and "put on a room face" in lines[0]
    assert np.allclose(on.emission_direction, [0.0, -1.0, 0.0], atol=1e-12)
    assert np.allclose(on.centre, [-1.5, 3.0 - SNAP_INSET_M, 1.25], atol=1e-12)
    assert np.allclose(np.abs(on.x_axis), [1.0, 0.0, 0.0], atol=1e-12) and on.x_axis[0] > 0
    assert np.linalg.det(np.asarray(on.world_from_light)[:3, :3]) == pytest.approx(1.0)
    scale = (1.5 + 0.013 * math.cos(math.radians(11.0))) / 1.5   # moved 1.3 cm up, along its old normal
    assert on.width == pytest.approx(0.6 * scale) and on.height == pytest.approx(0.3 * scale)
    assert on.custom["on_face"]["tilt_deg"] == pytest.approx(11.0)
    assert "on_face" in on.flags and "moved_inside_room" not in on.flags
    # with the rays' view centroid it moves along the line from the views, as the cone's section:
    # family seed 1 at 512 px, a flush panel fitted 9 cm above its ceiling and 12.6 cm off
    high = _tilted_rect([2.357, 3.324, -0.276], 8.0, 0.0, depth=1.8)
    high = dataclasses.replace(high, stats={**high.stats, "view_centroid": [0.0, 1.5, 0.0]})
    (on,), _ = lights_inside_room([high], np.eye(3), [-4, 0, -3], [4, 3.233, 3])
    t = (3.233 - SNAP_INSET_M - 1.5) / (3.324 - 1.5)
    assert np.allclose(on.centre, [2.357 * t, 3.233 - SNAP_INSET_M, -0.276 * t], atol=1e-12)
    assert on.width == pytest.approx(0.6 * t) and "moved_inside_room" in on.flags


def test_rect_fit_survives_stray_bright_points():
    """Family seed 8's flush panel (1.03 x 0.36 m): with 5 % of its bright points strays (another
    lamp's rays crossing its plane) the 0.5 - 99.5 % box of the bright points alone turned and
    widened the rect until every edge collapsed; with the 5 - 95 % box tried too the edges land
    within 2 cm."""
    from usdibl.spatial.light_extraction import shape

    rng = np.random.default_rng(4)
    ab = rng.uniform(-1.0, 1.0, size=(9000, 2))
    bright = (np.abs(ab[:, 0] - 0.1) <= 0.515) & (np.abs(ab[:, 1] + 0.05) <= 0.18)
    stray = rng.random(len(ab)) < 0.05 * bright.sum() / len(ab)
    bright |= stray & ~bright
    fit = shape.fit_rect_2d(ab, bright)
    assert fit.extent == pytest.approx([1.03, 0.36], abs=0.02)
    assert fit.centre == pytest.approx([0.1, -0.05], abs=0.01)
    collapsed = shape._rect_from_trim(ab, bright, shape.RECT_TRIM_PERCENTILES[0], shape.RECT_ANGLE_STEP_DEG)
    assert collapsed.errors > 2 * fit.errors            # the 0.5 - 99.5 % box alone, as before


def test_ball_centre_recentred_past_another_lamps_rays():
    """Family seed 8's 23 cm ball hangs 1.3 m from a flush panel whose stray bright rays crossed
    its window: the capture positions' mean directions, pulled towards the panel, met 21 cm off
    (every bright ray misclassified). Here 12 stray rays a probe beside about 44 of the ball's:
    the first centre 19 cm off (479 rays misclassified); taken again on the bright rays near it,
    0.6 cm (106), radius within 1 %."""
    from usdibl.spatial.light_extraction import shape
    from usdibl.spatial.light_extraction.rays import RaySet

    centre, r = np.array([0.26, 2.8, 0.27]), 0.12
    grid = [(x, y, z) for x in (-0.5, 0.5) for y in (1.0, 2.0) for z in (-0.5, 0.5)]
    rays, bright, g = _ball_rays(centre, r, grid)
    rng = np.random.default_rng(2)
    o_s, d_s, g_s = [], [], []
    for k, o in enumerate(np.asarray(grid, float)):       # 12 stray rays a probe towards the panel
        tgt = np.array([-0.64, 3.22, 1.0]) + rng.uniform(-1, 1, size=(12, 3)) * [0.5, 0.0, 0.18]
        v = tgt - o
        o_s.append(np.repeat(o[None], 12, 0))
        d_s.append(v / np.linalg.norm(v, axis=1, keepdims=True))
        g_s.append(np.full(12, k))
    o = np.concatenate([rays.o] + o_s)
    d = np.concatenate([rays.d] + d_s)
    y = np.concatenate([rays.y, np.full(96, 100.0)])
    both = RaySet(np.arange(len(y)), o, d, y, np.repeat(y[:, None], 3, 1), np.full(len(y), 1e-4))
    groups = np.concatenate([g] + g_s)
    c, rad, errors = shape.sphere_fit_rays(both, y > 50.0, groups)
    assert np.linalg.norm(c - centre) < 0.02
    assert abs(rad / r - 1) < 0.15
    old = shape.SPHERE_RECENTRE_ROUNDS
    try:
        shape.SPHERE_RECENTRE_ROUNDS = 0
        c0, _, e0 = shape.sphere_fit_rays(both, y > 50.0, groups)
    finally:
        shape.SPHERE_RECENTRE_ROUNDS = old
    assert np.linalg.norm(c0 - centre) > 0.05 and e0 > 2 * errors


def test_a_ball_made_a_disk_lies_where_its_rays_agree_not_on_a_misfitted_face():
    """Family seed 17 at 512 px through the whole stage: the head-on wall disk (true centre x =
    4.318) fitted as a ball centred at x = 4.397, its +X wall fitted at 4.387 (6.7 cm outside the
    true one): put on that face the disk lay 6.7 cm off (the match allows 5). The plane where its
    bright rays agree (its window's disk fit) lies at x = 4.325: the disk is put there. On the true
    box (that plane 0.7 cm behind the wall) it stays on the face; a plane tilted more than the face
    snap's angle, or none, leaves it on the face as before."""
    from usdibl.spatial.light_extraction.room import lights_inside_room

    truth = np.array([4.3179, 1.6966, 0.1055])
    alt = {"centre": [4.3248, 1.6902, 0.0807], "normal": [-0.99934, 0.00734, 0.03565], "radius": 0.636}

    def ball(stats):
        b = _ball([4.397, 1.697, 0.098], 0.63)
        return dataclasses.replace(b, stats={**b.stats, **stats})

    lo, hi = [-4.3, 0.0, -1.9], [4.387, 2.7, 1.9]                      # the stage's fitted +X wall
    fitted, = lights_inside_room([ball({"disk_alternative": alt})], np.eye(3), lo, hi)[0]
    old, = lights_inside_room([ball({})], np.eye(3), lo, hi)[0]
    assert fitted.shape == old.shape == "disk" and "ball_on_face" in fitted.flags
    assert np.linalg.norm(fitted.centre - truth) < 0.015                # measured 0.9 cm
    assert np.linalg.norm(old.centre - truth) > 0.06                    # on the fitted face: 6.7 cm
    assert np.allclose(fitted.emission_direction, [-1.0, 0.0, 0.0])
    true_box, = lights_inside_room([ball({"disk_alternative": alt})], np.eye(3), lo, [4.3179, 2.7, 1.9])[0]
    assert true_box.centre[0] == pytest.approx(4.3179 - 0.002)          # its plane lies behind: on the face
    tilted = {**alt, "normal": [-0.94, 0.342, 0.0]}                     # 20 degrees off the face
    on_face, = lights_inside_room([ball({"disk_alternative": tilted})], np.eye(3), lo, hi)[0]
    assert on_face.centre[0] == pytest.approx(4.387 - 0.002)
