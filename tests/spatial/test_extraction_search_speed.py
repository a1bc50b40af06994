"""The light search's two hot spots made local (tenth session): the rays near a point are
looked up per frame in a cone of directions, and a region's dilation runs in its bounding box.
Both must give exactly what the brute-force forms give (same rays, same order; same voxels)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings, strategies as st
from scipy import ndimage

from usdibl.spatial.light_extraction.ownership import OWN_DILATION_VOXELS, _region_mask
from usdibl.spatial.light_extraction.rays import SampleSet


def _samples(rng, kind: str):
    """Rays of 6 frames: lat-long-like (one origin per frame), mirror-ball-like (origins 3 cm
    apart), or one frame for every position (no frames: the brute-force fallback)."""
    n_per = 4000
    centres = rng.uniform(-1.5, 1.5, size=(6, 3))
    o = np.repeat(centres, n_per, axis=0)
    if kind == "ball":
        o = o + rng.normal(scale=0.03, size=o.shape)
    d = rng.normal(size=o.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    frame = np.zeros(len(o), np.int64) if kind == "shared" else np.repeat(np.arange(6), n_per)
    rad = rng.uniform(0.1, 10.0, size=(len(o), 3))
    rad[::97] = np.nan                                   # invalid samples are never returned
    return SimpleNamespace(origins=o, dirs=d, radiance=rad, solid_angle=np.full(len(o), 1e-4), frame=frame)


def _brute(smp: SampleSet, c, r):
    """The exact test over every ray, written out (the reference ``near_exhaustive`` is checked
    against it too)."""
    w = c - smp.o
    tt = np.einsum("ij,ij->i", w, smp.d)
    dist2 = np.einsum("ij,ij->i", w, w) - tt * tt
    return np.flatnonzero(smp.valid & (tt > 0) & (dist2 < r * r) & (smp.claimed == 0))


SETS = {k: SampleSet(_samples(np.random.default_rng(i), k)) for i, k in enumerate(("latlong", "ball", "shared"))}
SETS["latlong"].claimed[::5] = 3                         # claimed rays are left out


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from(sorted(SETS)),
       c=st.tuples(*[st.floats(-6.0, 6.0, allow_nan=False)] * 3),
       r=st.sampled_from([1e-3, 0.02, 0.1, 0.5, 2.0, 20.0]))
def test_near_is_the_brute_force_search(kind, c, r):
    smp = SETS[kind]
    c = np.asarray(c)
    got = smp.near(c, r)
    ref = _brute(smp, c, r)
    assert np.array_equal(got.idx, ref) and np.array_equal(smp.near_exhaustive(c, r), ref)
    assert np.array_equal(got.o, smp.o[ref]) and np.array_equal(got.y, smp.y[ref])


def test_near_at_an_origin_and_far_away():
    smp = SETS["latlong"]
    centre = smp.o[0]
    assert np.array_equal(smp.near(centre, 0.05).idx, _brute(smp, centre, 0.05))      # inside the cone apex
    far = np.array([50.0, 0.0, 0.0])
    got = smp.near(far, 0.3).idx
    assert np.array_equal(got, _brute(smp, far, 0.3)) and got.size < 20


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 40), edge=st.booleans())
def test_region_mask_is_the_whole_grid_dilation(seed, n, edge):
    rng = np.random.default_rng(seed)
    shape = (23, 17, 31)
    loc = rng.integers(0, shape, size=(n, 3))
    if edge:                                             # regions on the crop's faces and corners
        loc[0] = 0
        loc[-1] = np.asarray(shape) - 1
    got = _region_mask(SimpleNamespace(shape=shape), SimpleNamespace(loc=loc))
    ref = np.zeros(shape, bool)
    ref[tuple(loc.T)] = True
    ref = ndimage.binary_dilation(ref, structure=np.ones((3, 3, 3), bool), iterations=OWN_DILATION_VOXELS)
    assert np.array_equal(got, ref)


def _reference_fields(volume, lo, hi, y_all):
    """The dense window as it was built before the tenth session (three index arrays)."""
    shape = tuple(int(x) for x in (np.asarray(hi) - lo + 1))
    ijk = volume.ijk.astype(np.int64)
    sel = np.all((ijk >= lo) & (ijk <= np.asarray(hi)), axis=1)
    loc = tuple((ijk[sel] - lo).T)
    f = {k: np.zeros(shape, np.float32) for k in ("y", "q", "count")}
    rgb = np.zeros((3,) + shape, np.float32)
    ys = y_all[sel]
    var = np.maximum(volume.luminance_variance[sel].astype(np.float64), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        f["q"][loc] = np.where(ys * ys + var > 0, ys * ys / (ys * ys + var), 0.0)
    f["y"][loc] = ys
    f["count"][loc] = volume.count[sel].astype(np.float32)
    for c in range(3):
        rgb[c][loc] = volume.mean[sel, c]
    return f, rgb


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), whole=st.booleans())
def test_crop_fields_are_the_three_index_scatter(seed, whole):
    from usdibl.spatial.light_extraction.crop import Crop

    rng = np.random.default_rng(seed)
    dims = np.array([19, 11, 23])
    flat = rng.choice(int(np.prod(dims)), size=700, replace=False)
    ijk = np.stack(np.unravel_index(np.sort(flat), tuple(dims)), axis=1).astype(np.int32)
    mean = rng.uniform(0.0, 50.0, (len(ijk), 3)).astype(np.float32)
    mean[::13] = 0.0                                     # y = 0 and var = 0: q is 0
    var = rng.uniform(-1.0, 30.0, len(ijk)).astype(np.float32)      # a negative variance is 0
    grid = SimpleNamespace(voxel_size=0.05, dims=tuple(dims), bounds_min=(0.0, 0.0, 0.0),
                           bounds_max=tuple(dims * 0.05))
    vol = SimpleNamespace(grid=grid, ijk=ijk, mean=mean, luminance_variance=var,
                          count=rng.integers(1, 40, len(ijk)).astype(np.uint32))
    y = mean.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    lo, hi = (np.zeros(3, np.int64), dims - 1) if whole else (np.array([2, 1, 5]), np.array([15, 9, 20]))
    got = Crop(vol, lo, hi, y)
    ref, rgb = _reference_fields(vol, np.asarray(lo, np.int64), hi, y)
    for k, v in ref.items():
        assert np.array_equal(getattr(got, k), v), k
    assert np.array_equal(got.rgb, rgb) and got.shape == ref["y"].shape
