"""Focal volume: the native DDA kernel against a brute-force numpy reference and analytic cases."""
from __future__ import annotations

import math
import shutil
import subprocess
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usdibl import _native
from usdibl.errors import VolumeError
from usdibl.spatial import (
    GridSpec,
    bounds_from_rays,
    build_focal_volume,
    estimate_focal_memory,
    focal_surface_plane,
    read_focal_volume_vdb,
    reference_counts,
    reference_visits,
    sample_volume,
    voxel_size_from_footprint,
    write_focal_volume_vdb,
)

W = np.array([0.2126, 0.7152, 0.0722])


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def raw(o, d, r, grid, threads=1):
    """The kernel's float64 sums (what FocalVolume derives its float32 fields from)."""
    return _native.focal_accumulate(np.ascontiguousarray(o), np.ascontiguousarray(d),
                                    np.ascontiguousarray(r, dtype=np.float32), grid.bounds_min,
                                    grid.voxel_size, grid.dims, threads, 1e-8, 0)


def assert_matches_reference(o, d, r, grid, threads=1):
    """Counts exactly equal to the brute force; float64 sums equal to rounding."""
    out = raw(o, d, r, grid, threads)
    assert out["stats"]["anomalies"] == 0
    rays, vis = reference_visits(o, d, grid)
    ref_ijk, ref_count = reference_counts(o, d, grid)
    np.testing.assert_array_equal(out["ijk"], ref_ijk)
    np.testing.assert_array_equal(out["count"].astype(np.int64), ref_count)
    assert out["stats"]["voxel_updates"] == rays.size
    # sums: scatter the radiance of every visit
    keys = grid.flat_keys(vis)
    pos = np.searchsorted(grid.flat_keys(ref_ijk), keys)
    rr = np.asarray(r, dtype=np.float32).astype(np.float64)[rays]
    s = np.zeros((ref_ijk.shape[0], 3))
    np.add.at(s, pos, rr)
    np.testing.assert_allclose(out["sum_rgb"], s, rtol=1e-12, atol=1e-12)
    y = rr @ W
    ly = np.log(np.maximum(y, 1e-8))
    ls = np.zeros(ref_ijk.shape[0])
    np.add.at(ls, pos, ly)
    np.testing.assert_allclose(out["log_sum"], ls, rtol=1e-12, atol=1e-12)
    n = ref_count.astype(np.float64)
    ymean = np.zeros(ref_ijk.shape[0])
    np.add.at(ymean, pos, y)
    ymean /= n
    m2 = np.zeros(ref_ijk.shape[0])
    np.add.at(m2, pos, (y - ymean[pos]) ** 2)
    np.testing.assert_allclose(out["lum_m2"], m2, rtol=1e-9, atol=1e-12)
    return out


# ---------------------------------------------------------------------------------------------
# exactness against the brute force

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_rays_match_brute_force(seed):
    """Random rays, inside and outside the grid, on an uneven, offset grid."""
    rng = np.random.default_rng(seed)
    grid = GridSpec((-0.3, 0.1, -0.7), 0.125, (9, 6, 13))
    n = 4000
    o = rng.uniform(-1.5, 2.5, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    r = rng.uniform(0.0, 3.0, (n, 3)).astype(np.float32)
    out = assert_matches_reference(o, d, r, grid)
    st = out["stats"]
    assert st["rays_traced"] + st["rays_missed"] + st["rays_invalid"] == n
    assert st["rays_traced"] > 200 and st["rays_missed"] > 200


def lattice_rays(rng, n, dims, dirs):
    """Origins on voxel corners, edges and face centres (grid units), given directions."""
    o = rng.integers(-2, np.max(dims) + 3, (n, 3)) + rng.choice([0.0, 0.5], (n, 3))
    d = dirs[rng.integers(0, len(dirs), n)]
    return o.astype(np.float64), d


AXES = np.concatenate([np.eye(3), -np.eye(3)])
DIAGONALS = unit([[1, 1, 0], [1, -1, 0], [0, 1, 1], [-1, 0, -1], [1, 1, 1], [-1, 1, -1], [1, -1, -1],
                  [2, 1, 0], [1, 2, 2], [-3, 1, 2]])


@pytest.mark.parametrize("dirs", [AXES, DIAGONALS], ids=["axis-aligned", "through-edges-and-corners"])
def test_degenerate_rays_match_brute_force(dirs):
    """Rays along axes and through voxel edges/corners, starting on grid planes, in and out.

    The grid has voxel size 1 and origin 0, so plane crossings are exact and ties are real.
    """
    rng = np.random.default_rng(7)
    grid = GridSpec((0.0, 0.0, 0.0), 1.0, (7, 5, 6))
    o, d = lattice_rays(rng, 3000, grid.dims, dirs)
    r = rng.uniform(0.1, 2.0, (o.shape[0], 3)).astype(np.float32)
    assert_matches_reference(o, d, r, grid)


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(dims=st.tuples(*[st.integers(1, 12)] * 3), log_h=st.floats(-5, 4), seed=st.integers(0, 2**31),
       lattice=st.booleans(), f32=st.booleans())
def test_property_kernel_equals_brute_force(dims, log_h, seed, lattice, f32):
    """Any grid, any rays (on-lattice ones tie on edges and corners): exact agreement, 1 and 2 threads."""
    rng = np.random.default_rng(seed)
    h = 2.0 ** round(log_h * 3) if lattice else 10.0 ** log_h
    grid = GridSpec(tuple(rng.integers(-3, 3, 3) * h), h, dims)
    n = 300
    ext = np.asarray(dims) * h
    if lattice:
        o = np.asarray(grid.bounds_min) + np.round(rng.uniform(-0.5, 1.5, (n, 3)) * np.asarray(dims) * 2) / 2 * h
        d = rng.integers(-2, 3, (n, 3)).astype(np.float64)
        d[np.all(d == 0, axis=1)] = (0, 0, 1)
        d = unit(d)
    else:
        o = np.asarray(grid.bounds_min) + rng.uniform(-0.5, 1.5, (n, 3)) * ext
        d = unit(rng.normal(size=(n, 3)))
    if f32:
        o, d = o.astype(np.float32), d.astype(np.float32)
    r = rng.uniform(0, 2, (n, 3)).astype(np.float32)
    assert_matches_reference(o, d, r, grid, threads=1)
    assert_matches_reference(o, d, r, grid, threads=2)


def test_diagonal_through_corners_counts_each_voxel_once():
    """(1,1,1) from a corner: exactly the n diagonal voxels, none touched only at a corner."""
    grid = GridSpec((0, 0, 0), 1.0, (8, 8, 8))
    v = build_focal_volume([[0.0, 0.0, 0.0]], unit([[1, 1, 1]]), [[1, 1, 1]], grid, threads=1)
    np.testing.assert_array_equal(v.ijk, np.repeat(np.arange(8)[:, None], 3, axis=1))
    np.testing.assert_array_equal(v.count, np.ones(8))
    # a (1,1,0) ray in the plane z = 3 (a voxel face) belongs to the voxels above it (k = 3)
    v = build_focal_volume([[-1.0, -1.0, 3.0]], unit([[1, 1, 0]]), [[1, 1, 1]], grid, threads=1)
    np.testing.assert_array_equal(v.ijk, np.stack([np.arange(8), np.arange(8), np.full(8, 3)], 1))


def test_grazing_faces_and_planes():
    """Half-open voxels: a ray in the face x = 0 is inside (voxel 0), in x = nx it is outside."""
    grid = GridSpec((0, 0, 0), 0.5, (4, 4, 4))
    o = np.array([[0.0, -1.0, 0.75],    # in the min face x = 0, moving +y: column i = 0
                  [2.0, 0.25, -1.0],    # in the max face x = 2 (= nx h): outside, misses
                  [1.0, 0.25, 5.0],     # in the interior plane x = 1 (i = 2), moving -z
                  [0.25, 2.0, 0.25],    # in the max face y = 2: misses
                  [0.25, 0.0, 0.25]])   # in the min face y = 0, moving +x: j = 0
    d = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -1], [1, 0, 0], [1, 0, 0]], dtype=np.float64)
    r = np.ones((5, 3), np.float32)
    out = assert_matches_reference(o, d, r, grid)
    assert out["stats"]["rays_missed"] == 2
    v = build_focal_volume(o[[0]], d[[0]], r[[0]], grid)
    np.testing.assert_array_equal(v.ijk, [[0, j, 1] for j in range(4)])
    v = build_focal_volume(o[[2]], d[[2]], r[[2]], grid)
    np.testing.assert_array_equal(v.ijk, [[2, 0, k] for k in range(4)])


def test_rays_starting_inside_and_on_planes():
    """Origins inside the grid start in their own voxel; a start on a plane counts the voxel
    the ray moves into; rays pointing away from the grid, or behind, miss."""
    grid = GridSpec((0, 0, 0), 1.0, (6, 6, 6))
    o = np.array([[2.5, 2.5, 2.5], [3.0, 2.5, 2.5], [3.0, 2.5, 2.5], [-1, 3.5, 3.5], [7, 3.5, 3.5]])
    d = np.array([[1, 0, 0], [1, 0, 0], [-1, 0, 0], [-1, 0, 0], [1, 0, 0]], dtype=np.float64)
    r = np.ones((5, 3), np.float32)
    out = assert_matches_reference(o, d, r, grid)
    assert out["stats"]["rays_missed"] == 2 and out["stats"]["rays_traced"] == 3
    v = build_focal_volume(o[[0]], d[[0]], r[[0]], grid)
    np.testing.assert_array_equal(v.ijk[:, 0], [2, 3, 4, 5])
    v = build_focal_volume(o[[1]], d[[1]], r[[1]], grid)
    np.testing.assert_array_equal(v.ijk[:, 0], [3, 4, 5])
    v = build_focal_volume(o[[2]], d[[2]], r[[2]], grid)
    np.testing.assert_array_equal(v.ijk[:, 0], [0, 1, 2])


def test_inside_origins_random_match_brute_force():
    rng = np.random.default_rng(11)
    grid = GridSpec((1.0, 2.0, 3.0), 0.1, (10, 12, 8))
    n = 3000
    o = np.asarray(grid.bounds_min) + rng.uniform(0, 1, (n, 3)) * (np.asarray(grid.bounds_max) - grid.bounds_min)
    d = unit(rng.normal(size=(n, 3)))
    out = assert_matches_reference(o, d, rng.uniform(0, 1, (n, 3)), grid)
    assert out["stats"]["rays_traced"] == n


@pytest.mark.parametrize("h,bmin,scale", [(1e3, (-1e3, -1e3, -1e3), 2e3), (1e-6, (1e-3, 0.0, -2e-5), 3e-5)],
                         ids=["huge-voxels", "tiny-voxels"])
def test_huge_and_tiny_voxels(h, bmin, scale):
    rng = np.random.default_rng(3)
    grid = GridSpec(bmin, h, (2, 30, 17) if h > 1 else (31, 29, 30))
    n = 2000
    centre = np.asarray(grid.bounds_min) + 0.5 * (np.asarray(grid.bounds_max) - grid.bounds_min)
    o = centre + rng.uniform(-1, 1, (n, 3)) * scale
    d = unit(rng.normal(size=(n, 3)))
    out = assert_matches_reference(o, d, rng.uniform(0, 1, (n, 3)), grid)
    assert out["stats"]["rays_traced"] > 100


def test_float32_rays_match_brute_force():
    rng = np.random.default_rng(5)
    grid = GridSpec((0, 0, 0), 0.2, (8, 8, 8))
    o = rng.uniform(-0.5, 2.1, (2000, 3)).astype(np.float32)
    d = unit(rng.normal(size=(2000, 3))).astype(np.float32)
    assert_matches_reference(o, d, rng.uniform(0, 1, (2000, 3)), grid)


def test_invalid_rays_are_skipped_and_counted():
    rng = np.random.default_rng(9)
    grid = GridSpec((0, 0, 0), 0.25, (8, 8, 8))
    n = 500
    o = rng.uniform(0, 2, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    r = rng.uniform(0, 1, (n, 3)).astype(np.float32)
    good = build_focal_volume(o, d, r, grid, threads=1)
    bo, bd, br = o.copy(), d.copy(), r.copy()
    bo[0, 0] = np.nan
    bd[1, 2] = np.inf
    br[2, 1] = np.nan
    br[3, 0] = -np.inf
    bd[4] = 0.0
    bad = build_focal_volume(np.vstack([o, bo[:5]]), np.vstack([d, bd[:5]]), np.vstack([r, br[:5]]), grid, threads=1)
    assert bad.stats["rays_invalid"] == 5
    assert bad.stats["rays_traced"] == good.stats["rays_traced"]
    np.testing.assert_array_equal(bad.ijk, good.ijk)
    np.testing.assert_array_equal(bad.count, good.count)
    np.testing.assert_array_equal(bad.mean, good.mean)
    assert np.all(np.isfinite(bad.mean))


# ---------------------------------------------------------------------------------------------
# statistics

def test_mean_of_known_radiance():
    """Three rays of known radiance cross voxel (1, 1, 1); its mean is theirs."""
    grid = GridSpec((0, 0, 0), 1.0, (3, 3, 3))
    o = np.array([[-1, 1.5, 1.5], [1.5, -1, 1.5], [1.2, 1.7, -1]])
    d = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    r = np.array([[1, 2, 3], [4, 5, 6], [10, 0, 0.5]], np.float32)
    v = build_focal_volume(o, d, r, grid)
    row = v.index_of([1, 1, 1])
    assert v.count[row] == 3
    np.testing.assert_allclose(v.mean[row], r.astype(np.float64).mean(axis=0), rtol=1e-6)
    assert v.index_of([0, 0, 0]) == -1  # no ray reached it: absent


def test_variance_of_two_radiances_is_analytic():
    """n_a rays of radiance a and n_b of b through one voxel: population variances p q (x_a - x_b)^2."""
    grid = GridSpec((0, 0, 0), 1.0, (1, 1, 1))
    na, nb = 30, 10
    a, b = np.array([2.0, 1.0, 0.5]), np.array([0.1, 0.3, 4.0])
    o = np.tile([[-1.0, 0.5, 0.5]], (na + nb, 1)) + np.r_[0, 0.3, 0.1] * np.linspace(-1, 1, na + nb)[:, None]
    d = np.tile([[1.0, 0.0, 0.0]], (na + nb, 1))
    r = np.vstack([np.tile(a, (na, 1)), np.tile(b, (nb, 1))]).astype(np.float32)
    v = build_focal_volume(o, d, r, grid, threads=2)
    assert v.count.tolist() == [na + nb]
    p, q = na / (na + nb), nb / (na + nb)
    ya, yb = float(a.astype(np.float32).astype(np.float64) @ W), float(b.astype(np.float32).astype(np.float64) @ W)
    np.testing.assert_allclose(v.luminance_variance[0], p * q * (ya - yb) ** 2, rtol=1e-6)
    np.testing.assert_allclose(v.log_luminance_variance[0], p * q * (math.log(ya) - math.log(yb)) ** 2, rtol=1e-6)


def wall_rays(rng, n_origins=6, res=96, textured=True):
    """Rays from capture points on the plane z = 0 to a wall at z = 1 whose radiance is a
    function of the wall point only (a Lambertian wall)."""
    origins = rng.uniform(-0.15, 0.15, (n_origins, 3)) * [1, 1, 0]
    u = (np.arange(res) + 0.5) / res * 1.0 - 0.5
    wall = np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    wall = np.c_[wall, np.ones(len(wall))]
    o = np.repeat(origins, len(wall), axis=0)
    target = np.tile(wall, (n_origins, 1))
    d = unit(target - o)
    if textured:
        lum = 0.2 + np.where((np.floor(target[:, 0] * 16) + np.floor(target[:, 1] * 16)) % 2 == 0, 1.0, 0.05)
    else:
        lum = np.full(len(o), 0.7)
    return o, d, np.repeat(lum[:, None], 3, axis=1).astype(np.float32)


def test_log_luminance_variance_zero_on_constant_field_positive_where_radiances_cross():
    rng = np.random.default_rng(2)
    grid = GridSpec((-0.6, -0.6, 0.0), 1 / 64, (77, 77, 64))
    o, d, r = wall_rays(rng, textured=False)
    flat = build_focal_volume(o, d, r, grid)
    assert flat.log_luminance_variance.max() < 1e-10
    assert flat.luminance_variance.max() < 1e-10
    o, d, r = wall_rays(rng, textured=True)
    tex = build_focal_volume(o, d, r, grid)
    crossed = tex.count >= 4
    assert np.any(tex.log_luminance_variance[crossed] > 0.1)
    # photo-consistency: lower log variance at the wall than half-way to it
    z = tex.ijk[:, 2]
    at_wall = crossed & (z == 63)
    halfway = crossed & (z == 32)
    assert np.median(tex.log_luminance_variance[at_wall]) < 0.5 * np.median(tex.log_luminance_variance[halfway])


def test_long_accumulation_does_not_drift():
    """1e7 rays of radiance 1e4 + 1 through one voxel: the float64 mean is exact."""
    n = 10_000_000
    grid = GridSpec((0, 0, 0), 1.0, (1, 1, 1))
    o = np.empty((n, 3), np.float32)
    o[:] = (-1.0, 0.5, 0.5)
    d = np.empty((n, 3), np.float32)
    d[:] = (1.0, 0.0, 0.0)
    r = np.full((n, 3), 1e4 + 1, np.float32)
    v = build_focal_volume(o, d, r, grid, threads=2)
    assert v.count.tolist() == [n]
    assert v.mean[0].tolist() == [10001.0, 10001.0, 10001.0]
    assert v.luminance_variance[0] < 1e-6
    assert v.log_luminance_variance[0] < 1e-9


def test_thread_count_does_not_change_the_result():
    rng = np.random.default_rng(4)
    grid = GridSpec((0, 0, 0), 1 / 32, (32, 32, 32))
    n = 20000
    o = rng.uniform(-0.2, 1.2, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    # dyadic radiances: every partial RGB sum is exact, so the means are bit-identical
    r = (rng.integers(1, 64, (n, 3)) / 8.0).astype(np.float32)
    v1 = build_focal_volume(o, d, r, grid, threads=1)
    v2 = build_focal_volume(o, d, r, grid, threads=2)
    assert v2.stats["threads"] == 2 and v2.stats["bricks_allocated"] > v2.stats["bricks"]
    np.testing.assert_array_equal(v1.ijk, v2.ijk)
    np.testing.assert_array_equal(v1.count, v2.count)
    np.testing.assert_array_equal(v1.mean, v2.mean)
    np.testing.assert_allclose(v1.luminance_variance, v2.luminance_variance, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(v1.log_luminance_variance, v2.log_luminance_variance, rtol=1e-5, atol=1e-9)
    for key in ("rays_traced", "rays_missed", "rays_invalid", "voxel_updates", "voxels"):
        assert v1.stats[key] == v2.stats[key]


def test_kernel_releases_the_gil():
    """Python keeps running while the kernel traces (no long gap between loop iterations)."""
    rng = np.random.default_rng(12)
    grid = GridSpec((0, 0, 0), 1 / 64, (64, 64, 64))
    n = 1_500_000
    o = rng.uniform(0.4, 0.6, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    r = np.ones((n, 3), np.float32)
    done = threading.Event()
    took = []

    def work():
        t = time.perf_counter()
        build_focal_volume(o, d, r, grid, threads=1)
        took.append(time.perf_counter() - t)
        done.set()

    th = threading.Thread(target=work)
    th.start()
    gaps, last = [], time.perf_counter()
    while not done.is_set():
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
        time.sleep(0.001)
    th.join()
    assert took and took[0] > 0.2, "workload too small to tell"
    assert len(gaps) > 20 and max(gaps[1:]) < 0.5 * took[0]


def test_sparse_single_ray_stores_only_its_voxels():
    grid = GridSpec((0, 0, 0), 1.0, (256, 256, 256))
    v = build_focal_volume([[-1, 100.5, 7.5]], [[1, 0, 0]], [[1, 1, 1]], grid, threads=2)
    assert len(v) == 256 and v.stats["voxels"] == 256
    assert v.stats["bricks"] == 32  # 256 / 8 bricks along x, 32 KiB each
    assert v.stats["accumulator_bytes"] < 8 << 20  # not the 1 GiB of a dense 256^3 x 64 B
    assert np.all(v.count == 1) and np.all(np.isfinite(v.mean))


def test_memory_estimate_matches_the_bricks_touched():
    rng = np.random.default_rng(8)
    grid = GridSpec((0, 0, 0), 1 / 200, (200, 200, 200))
    n = 4000
    o = rng.uniform(0.45, 0.55, (n, 3)) * [0.1, 1, 1]
    d = unit(rng.normal(size=(n, 3)) + [12.0, 0, 0])  # a cone along +x: about a thousand bricks
    est = estimate_focal_memory(o, d, grid, threads=2, exact=True)
    v = build_focal_volume(o, d, np.ones((n, 3), np.float32), grid, threads=2)
    assert est["bricks_per_thread_sum"] == pytest.approx(v.stats["bricks_allocated"], rel=0.05)
    assert est["bricks_union"] == pytest.approx(v.stats["bricks"], rel=0.05)
    assert est["bound_bytes"] >= est["estimate_bytes"]


def test_memory_refusal_names_the_estimate():
    rng = np.random.default_rng(0)
    grid = GridSpec((0, 0, 0), 1 / 1024, (1024, 1024, 1024))
    n = 100_000
    o = rng.uniform(0, 1, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    r = np.ones((n, 3), np.float32)
    est = estimate_focal_memory(o, d, grid, threads=2)
    assert est["exact"] and est["estimate_bytes"] > 10 * 2**30
    with pytest.raises(VolumeError, match=r"estimated [0-9.]+ GiB .* over the limit of 1 GiB"):
        build_focal_volume(o, d, r, grid, threads=2, max_bytes=1 << 30)


# ---------------------------------------------------------------------------------------------
# grid helpers

def test_grid_spec_and_footprint():
    g = GridSpec.from_bounds((-1, 0, 2), (1, 0.95, 2.1), 0.1)
    assert g.dims == (20, 10, 1)
    np.testing.assert_allclose(g.bounds_max, (1.0, 1.0, 2.1))
    np.testing.assert_allclose(g.centres([[0, 0, 0]]), [[-0.95, 0.05, 2.05]])
    assert voxel_size_from_footprint(2048, 2.0) == pytest.approx(2 * math.pi * 2 / 2048)
    assert 0.006 < voxel_size_from_footprint(2048, 2.0) < 0.0065
    with pytest.raises(VolumeError):
        GridSpec((0, 0, 0), 0.0, (1, 1, 1))
    with pytest.raises(VolumeError):
        GridSpec((0, 0, 0), 1e-9, (4096, 4096, 4096))
    o = np.array([[0, 0, 0], [1, 1, 1], [np.nan, 0, 0]])
    d = np.array([[1, 0, 0], [0, -2, 0], [1, 0, 0]])
    lo, hi = bounds_from_rays(o, d, max_distance=3.0)
    np.testing.assert_allclose(lo, [0, -2, 0])
    np.testing.assert_allclose(hi, [3, 1, 1])
    lo, hi = bounds_from_rays(o, d, bounds=([0, 0, 0], [1, 2, 3]), padding=0.5)
    np.testing.assert_allclose(hi, [1.5, 2.5, 3.5])


# ---------------------------------------------------------------------------------------------
# lookups

def test_sample_volume_nearest_and_trilinear():
    grid = GridSpec((0, 0, 0), 1.0, (4, 4, 4))
    # two rays: one through row (i, 1, 1) with radiance 1, one through (i, 1, 2) with radiance 3
    o = np.array([[-1, 1.5, 1.5], [-1, 1.5, 2.5]])
    d = np.array([[1, 0, 0], [1, 0, 0]], dtype=np.float64)
    r = np.array([[1, 1, 1], [3, 3, 3]], np.float32)
    v = build_focal_volume(o, d, r, grid)
    c = grid.centres([[2, 1, 1], [2, 1, 2]])
    np.testing.assert_array_equal(sample_volume(v, c, method="nearest"), [[1, 1, 1], [3, 3, 3]])
    np.testing.assert_allclose(sample_volume(v, c), [[1, 1, 1], [3, 3, 3]])
    mid = np.array([[2.5, 1.5, 2.0], [2.5, 1.5, 2.25]])
    np.testing.assert_allclose(sample_volume(v, mid)[:, 0], [2.0, 2.5], rtol=1e-6)
    # outside the grid, and where nothing was reached: fill
    far = np.array([[-5.0, 0, 0], [0.5, 3.5, 0.5]])
    np.testing.assert_array_equal(sample_volume(v, far, fill=-1.0), -np.ones((2, 3)))
    np.testing.assert_array_equal(sample_volume(v, c, field="count", method="nearest"), [1, 1])


def test_focal_surface_plane_is_sharp_at_the_wall():
    rng = np.random.default_rng(1)
    grid = GridSpec((-0.6, -0.6, 0.0), 1 / 128, (154, 154, 132))
    o, d, r = wall_rays(rng, n_origins=8, res=256)
    v = build_focal_volume(o, d, r, grid)
    img = focal_surface_plane(v, (0, 0, 0.995), (0, 0, -1), 0.6, 512)  # its speed: usdibl bench focal
    assert img.shape == (512, 512, 3) and img.dtype == np.float32
    off = focal_surface_plane(v, (0, 0, 0.6), (0, 0, -1), 0.6, 256)
    # contrast of the checkerboard: sharp on the wall, blurred in front of it
    assert img[..., 1].std() > 2.0 * off[..., 1].std()
    assert img[..., 1].std() > 0.3


# ---------------------------------------------------------------------------------------------
# OpenVDB

def test_vdb_round_trip_and_vdb_print(tmp_path):
    rng = np.random.default_rng(6)
    grid = GridSpec((-1.0, 0.5, 2.0), 0.05, (40, 30, 20))
    n = 5000
    o = rng.uniform(-1.2, 1.5, (n, 3)) + [0, 1.0, 2.5]
    d = unit(rng.normal(size=(n, 3)))
    r = rng.uniform(0, 5, (n, 3)).astype(np.float32)
    v = build_focal_volume(o, d, r, grid)
    path = write_focal_volume_vdb(v, tmp_path / "vol" / "focal.0001.vdb", parameters={"stride": 2, "note": "x"})
    assert path.is_file() and not list(path.parent.glob(".*tmp"))
    w = read_focal_volume_vdb(path)
    assert w.grid == v.grid
    np.testing.assert_array_equal(w.ijk, v.ijk)
    np.testing.assert_array_equal(w.count, v.count)
    np.testing.assert_array_equal(w.mean, v.mean)
    np.testing.assert_array_equal(w.luminance_variance, v.luminance_variance)
    np.testing.assert_array_equal(w.log_luminance_variance, v.log_luminance_variance)
    assert w.stats["rays_traced"] == v.stats["rays_traced"]
    raw_file = _native.read_grids(str(path))
    assert raw_file["metadata"]["units"] == "nits"
    assert raw_file["metadata"]["sample_count"] == v.stats["rays_traced"]
    for g in raw_file["grids"]:
        assert g["grid_class"] == "fog volume"
        np.testing.assert_allclose(g["voxel_size"], [0.05] * 3)
        np.testing.assert_allclose(g["translation"], np.asarray(grid.bounds_min) + 0.025)
    if shutil.which("vdb_print") is None:
        pytest.skip("vdb_print (libopenvdb-tools) not installed")
    text = subprocess.run(["vdb_print", "-l", str(path)], check=True, capture_output=True, text=True).stdout
    for name in ("radiance", "count", "variance", "log_luminance_variance"):
        assert f"Name: {name}" in text
    assert text.count("class: fog volume") == 4
    assert text.count("voxel size: 0.05") == 4
    assert "Tree_vec3s" in text and "blosc" in text
    assert text.count(f"Number of active voxels:       {len(v):,}") == 4


def test_read_rejects_non_vdb(tmp_path):
    p = tmp_path / "x.vdb"
    p.write_bytes(b"not a vdb")
    with pytest.raises(VolumeError):
        read_focal_volume_vdb(p)
    with pytest.raises(VolumeError):
        read_focal_volume_vdb(tmp_path / "missing.vdb")


# ---------------------------------------------------------------------------------------------
# slabs: the spatial partition of a distributed build

SLAB_FIELDS = ("ijk", "count", "sum_rgb", "lum_m2", "log_sum", "log_sumsq")


def _slab_rays(rng, grid, n, lattice):
    if lattice:  # origins on voxel corners, edges and face centres, directions that tie on planes
        o = np.asarray(grid.bounds_min) + (rng.integers(-2, np.max(grid.dims) + 3, (n, 3)) +
                                           rng.choice([0.0, 0.5], (n, 3))) * grid.voxel_size
        d = np.concatenate([AXES, DIAGONALS])[rng.integers(0, len(AXES) + len(DIAGONALS), n)]
    else:
        lo, hi = np.asarray(grid.bounds_min), np.asarray(grid.bounds_max)
        o = rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), (n, 3))
        d = unit(rng.normal(size=(n, 3)))
    return o, d, rng.uniform(0.0, 4.0, (n, 3)).astype(np.float32)


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(dims=st.tuples(st.integers(1, 40), st.integers(1, 9), st.integers(1, 9)), slab=st.integers(1, 24),
       seed=st.integers(0, 2**31), lattice=st.booleans(), threads=st.sampled_from([1, 2]))
def test_property_slabs_concatenate_to_the_whole_grid_bit_for_bit(dims, slab, seed, lattice, threads):
    """Each slab traverses only its part of every ray; joined, the slabs are the whole-grid run's bits."""
    from usdibl.spatial.focal_volume import build_focal_partial, concatenate_focal_slabs, slab_ranges

    rng = np.random.default_rng(seed)
    grid = GridSpec(tuple(rng.integers(-3, 3, 3) * 0.25), 0.25 if lattice else 0.173, dims)
    o, d, r = _slab_rays(rng, grid, 400, lattice)
    whole = build_focal_partial(o, d, r, grid, threads=threads)
    ranges = slab_ranges(grid, slab)
    assert ranges[0][0] == 0 and ranges[-1][1] == dims[0] and all(b - a <= -(-slab // 8) * 8 for a, b in ranges)
    parts = [build_focal_partial(o, d, r, grid, threads=threads, x_range=xr) for xr in ranges]
    assert all(p.stats["anomalies"] == 0 for p in parts)
    joined = concatenate_focal_slabs(parts[::-1])  # any order in
    for f in SLAB_FIELDS:
        np.testing.assert_array_equal(getattr(joined, f), getattr(whole, f), err_msg=f)
    assert joined.stats["voxel_updates"] == whole.stats["voxel_updates"]
    assert joined.stats["rays_traced"] == whole.stats["rays_traced"] and joined.stats["slabs"] == len(ranges)


def test_slab_of_one_column_equals_the_brute_force():
    """A one-voxel-wide slab in the middle: exactly the brute force's voxels of that column."""
    from usdibl.spatial.focal_volume import build_focal_partial

    rng = np.random.default_rng(11)
    grid = GridSpec((0.0, 0.0, 0.0), 1.0, (7, 5, 6))
    o, d = lattice_rays(rng, 3000, grid.dims, np.concatenate([AXES, DIAGONALS]))
    r = rng.uniform(0.1, 2.0, (o.shape[0], 3)).astype(np.float32)
    ref_ijk, ref_count = reference_counts(o, d, grid)
    col = ref_ijk[:, 0] == 3
    p = build_focal_partial(o, d, r, grid, threads=1, x_range=(3, 4))
    np.testing.assert_array_equal(p.ijk, ref_ijk[col])
    np.testing.assert_array_equal(p.count.astype(np.int64), ref_count[col])
    assert p.stats["voxel_updates"] == int(ref_count[col].sum()) and p.stats["x_range"] == [3, 4]


def test_slab_joining_rejects_gaps_overlaps_and_other_rays():
    from usdibl.spatial.focal_volume import build_focal_partial, concatenate_focal_slabs

    rng = np.random.default_rng(2)
    grid = GridSpec((-1.0, -1.0, -1.0), 0.125, (24, 8, 8))
    o, d, r = _slab_rays(rng, grid, 500, False)
    a = build_focal_partial(o, d, r, grid, threads=1, x_range=(0, 8))
    b = build_focal_partial(o, d, r, grid, threads=1, x_range=(8, 16))
    c = build_focal_partial(o, d, r, grid, threads=1, x_range=(16, 24))
    with pytest.raises(VolumeError, match="does not start at x = 8"):
        concatenate_focal_slabs([a, c])
    with pytest.raises(VolumeError, match="end at x = 16"):
        concatenate_focal_slabs([a, b])
    other = build_focal_partial(o[:400], d[:400], r[:400], grid, threads=1, x_range=(16, 24))
    with pytest.raises(VolumeError, match="different rays"):
        concatenate_focal_slabs([a, b, other])
    with pytest.raises(VolumeError, match="x_range"):
        build_focal_partial(o, d, r, grid, threads=1, x_range=(5, 30))


# ---------------------------------------------------------------------------------------------
# the package's steps alone


def test_kernel_luminance_weights_are_the_kernels():
    """luminance_variance is of KERNEL_LUMINANCE_WEIGHTS' luminance (the merge depends on it)."""
    from usdibl.spatial.focal_volume import KERNEL_LUMINANCE_WEIGHTS

    g = GridSpec((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
    o = np.array([[0.5, 0.5, -1.0]] * 2)
    d = np.array([[0.0, 0.0, 1.0]] * 2)
    rgb = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 5.0]], np.float32)   # luminance from R alone, B alone
    v = build_focal_volume(o, d, rgb, g, threads=1)
    y = rgb.astype(np.float64) @ np.asarray(KERNEL_LUMINANCE_WEIGHTS)
    assert v.count.tolist() == [2]
    np.testing.assert_allclose(v.luminance_variance[0], np.var(y), rtol=1e-6)
    assert abs(np.var(y) - np.var(rgb @ np.array([0.2126, 0.7152, 0.0723]))) > 1e-6   # would tell other weights


def test_as_rays_keeps_float32_and_widens_the_rest():
    from usdibl.spatial.focal.grid import as_rays

    o32, d32 = as_rays(np.zeros((4, 3), np.float32), np.ones((4, 3), np.float32))
    assert o32.dtype == d32.dtype == np.float32
    o, d = as_rays(np.zeros((4, 3), np.float32), np.ones((4, 3), np.int32))
    assert o.dtype == d.dtype == np.float64
    with pytest.raises(VolumeError, match=r"both be \(N, 3\)"):
        as_rays(np.zeros((4, 3)), np.zeros((3, 3)))


def test_slab_ranges_are_whole_bricks():
    from usdibl.spatial.focal.grid import BRICK_EDGE
    from usdibl.spatial.focal_volume import slab_ranges

    g = GridSpec((0.0, 0.0, 0.0), 1.0, (21, 2, 2))
    assert slab_ranges(g, 5) == [(0, 8), (8, 16), (16, 21)]
    assert all((i1 - i0) % BRICK_EDGE == 0 for i0, i1 in slab_ranges(g, 9)[:-1])
    with pytest.raises(VolumeError, match="slab width"):
        slab_ranges(g, 0)


def test_focal_surface_res_limit_is_named():
    from usdibl.spatial.focal.sampling import MAX_SURFACE_RES

    g = GridSpec((0.0, 0.0, 0.0), 1.0, (2, 2, 2))
    v = build_focal_volume(np.array([[0.5, 0.5, -1.0]]), np.array([[0.0, 0.0, 1.0]]), np.ones((1, 3)), g, threads=1)
    with pytest.raises(VolumeError, match=rf"res must be in \[1, {MAX_SURFACE_RES}\]"):
        focal_surface_plane(v, (1, 1, 1), (0, 0, 1), 1.0, MAX_SURFACE_RES + 1)
