"""The far field over a probe video (issue 15 part 2) against an analytic changing sky.

The set: a 6 x 3 x 5 m room (x in [-3, 3], y in [0, 3], z in [-2.5, 2.5]) whose walls read 2 nits,
with one 1.6 x 1.2 m window in the +X wall; behind it a sky of 200 + 800 max(d_y, 0) nits and a
sun of 5000 nits (0.12 rad). The take's frames are exact lat-longs (3 x 3 sub-pixel rays a
pixel) in which the sky is multiplied by the frame's cloud factor (the truth) and, optionally, a
"car" darkens a patch of it. The truth of each frame's far field is the static dome times that
factor (and the car), so the per-frame mean radiance over the mask is known exactly.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from usdibl.probe.latlong import latlong_directions, latlong_solid_angles, latlong_to_world
from usdibl.spatial.farfield import escape_mask
from usdibl.spatial.farfield_tracking import FAR_VARY_TOLERANCE, seen_through_openings, track_far_field

LUMA = np.array([0.2126, 0.7152, 0.0722])
WINDOW = {"corners": np.array([[3.0, 1.0, -0.8], [3.0, 1.0, 0.8], [3.0, 2.2, 0.8], [3.0, 2.2, -0.8]]),
          "normal_out": np.array([1.0, 0.0, 0.0])}
SUN = np.array([0.8, 0.35, 0.1]) / np.linalg.norm([0.8, 0.35, 0.1])
WALL = 2.0
DOME_W = 64
#: the issue's tracking target (3 %), applied to the far field's per-frame mean radiance
TARGET = 0.03


def sky(d: np.ndarray) -> np.ndarray:
    base = 200.0 + 800.0 * np.maximum(d[..., 1], 0.0)
    sun = np.where(d @ SUN > np.cos(0.12), 5000.0, 0.0)
    rgb = (base + sun)[..., None] * np.array([0.8, 0.9, 1.1])
    return np.where((d[..., 0] > 0)[..., None], rgb, 0.0)


def car(d: np.ndarray, k: int, frames: int) -> np.ndarray:
    """A dark patch crossing low in the view (azimuth moving with the frame), factor 0.1."""
    az = np.arctan2(d[..., 2], d[..., 0])
    centre = -0.3 + 0.6 * k / max(frames - 1, 1)
    inside = (np.abs(az - centre) < 0.1) & (d[..., 1] < -0.02) & (d[..., 1] > -0.2)
    return np.where(inside, 0.1, 1.0)


def _through_window(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (3.0 - o[0]) / d[..., 0]
    p = o + t[..., None] * d
    return (d[..., 0] > 0) & (p[..., 1] > 1.0) & (p[..., 1] < 2.2) & (np.abs(p[..., 2]) < 0.8)


def frame(o: np.ndarray, cloud: float, width: int = 128, car_k: tuple[int, int] | None = None,
          rng: np.random.Generator | None = None, noise: float = 0.0) -> np.ndarray:
    h, s = width // 2, 3
    k = (np.arange(s) + 0.5) / s
    u = (np.arange(width)[None, :, None, None] + k[None, None, None, :]) / width
    v = (np.arange(h)[:, None, None, None] + k[None, None, :, None]) / h
    u, v = np.broadcast_arrays(u, v)
    d = latlong_to_world(u, v)
    through = _through_window(o, d)
    rad = np.where(through[..., None], sky(d) * cloud * (1.0 if car_k is None else car(d, *car_k)[..., None]), WALL)
    img = rad.mean(axis=(2, 3))
    if rng is not None and noise:
        img = img * (1.0 + noise * rng.standard_normal(img.shape))
    return img.astype(np.float32)


def static_dome() -> tuple[np.ndarray, np.ndarray]:
    """The sky averaged over 4 x 4 directions in each texel (a static dome is a mean of the
    samples in each texel), masked to the window's half-space."""
    h, s = DOME_W // 2, 4
    k = (np.arange(s) + 0.5) / s
    u = (np.arange(DOME_W)[None, :, None, None] + k[None, None, None, :]) / DOME_W
    v = (np.arange(h)[:, None, None, None] + k[None, None, :, None]) / h
    u, v = np.broadcast_arrays(u, v)
    mask = escape_mask(DOME_W, [WINDOW])
    return (sky(latlong_to_world(u, v)).mean(axis=(2, 3)) * mask[..., None]).astype(np.float32), mask


def mean_radiance(dome: np.ndarray, mask: np.ndarray) -> float:
    sa = np.broadcast_to(latlong_solid_angles(DOME_W, DOME_W // 2).reshape(DOME_W // 2, -1), mask.shape) * mask
    return float(((dome.astype(np.float64) @ LUMA) * sa).sum() / sa.sum())


def _poses(positions) -> np.ndarray:
    out = np.tile(np.eye(4), (len(positions), 1, 1))
    out[:, :3, 3] = positions
    return out


def test_a_cloud_over_the_sun_is_tracked_per_frame_within_3_percent():
    static, mask = static_dome()
    clouds = np.array([1.0, 1.0, 0.8, 0.5, 0.35, 0.5, 0.9, 1.0])
    positions = [(0.2 * np.sin(k), 1.5, 0.3 * np.cos(k)) for k in range(len(clouds))]  # a moving probe
    images = [frame(np.array(p), c) for p, c in zip(positions, clouds)]
    res = track_far_field(static, mask, [WINDOW], images, _poses(positions), range(1001, 1009))
    assert res.measured.all() and res.seen.min() >= 6 and res.varies
    truth = mean_radiance(static, mask) * clouds
    err = np.abs(res.mean_radiance - truth) / truth
    assert err.max() < TARGET, err
    assert np.abs(res.ratio @ LUMA - clouds).max() < TARGET * clouds.min()
    # a texture where it changes: the two full-sun frames at the start share one
    assert res.segments[0] == [1001, 1002] and len(res.domes) == len(res.segments) >= 5
    for first, dome in res.domes.items():
        assert dome.dtype == np.float32
        k = first - 1001
        assert abs(mean_radiance(dome, mask) / truth[k] - 1) < TARGET
        assert np.all(dome[~mask] == 0)


def test_a_car_passing_changes_only_what_it_covers():
    static, mask = static_dome()
    n = 5
    o = np.array([0.0, 1.5, 0.0])
    images = [frame(o, 1.0, car_k=(k, n)) for k in range(n)]
    res = track_far_field(static, mask, [WINDOW], images, _poses([o] * n), all_domes=True)
    # the robust ratio rejects the car's texels; those half under it pull the sums (3 %: the
    # price of sums, docs/tracking.md)
    assert np.abs(res.ratio @ LUMA - 1.0).max() < 0.035
    assert not res.varies  # a car this size leaves the far field's mean within 1 %
    d = latlong_directions(DOME_W, DOME_W // 2, np.float64)
    y_static = static.astype(np.float64) @ LUMA
    darkened = 0
    for k in range(n):
        truth = sky(d) * car(d, k, n)[..., None] * mask[..., None]
        assert abs(res.mean_radiance[k] / mean_radiance(truth, mask) - 1) < TARGET, k
        y = res.domes[k].astype(np.float64) @ LUMA
        seen = seen_through_openings(d.reshape(-1, 3), o, [WINDOW], np.pi / 64).reshape(mask.shape)
        under = (car(d, k, n) < 1) & mask & seen  # seen texels under the car
        darkened += int(under.sum())
        assert np.all(y[under] < 0.6 * y_static[under]), k  # the car is in the frame's dome
        far = ~ndimage.binary_dilation(car(d, k, n) < 1) & mask  # a texel off the car's edge
        off = np.abs(y[far] / np.maximum(y_static[far] * (res.ratio[k] @ LUMA), 1e-9) - 1)
        # the static dome x the ratio off the car; a few texels (of 1012) on the sun's edge,
        # rejected from the ratio, read from their own four frame pixels
        assert np.median(off) < 1e-4 and off.max() < 0.1 and (off > 1e-3).sum() <= 4
    assert darkened >= 3  # the car was seen (it crosses the window's edge in the first and last frames)


def test_a_steady_far_field_with_noise_gets_no_time_samples():
    static, mask = static_dome()
    rng = np.random.default_rng(5)
    o = np.array([0.0, 1.5, 0.0])
    images = [frame(o, 1.0, rng=rng, noise=0.02) for _ in range(12)]  # 2 % per pixel
    res = track_far_field(static, mask, [WINDOW], images, _poses([o] * 12))
    assert not res.varies and res.domes == {} and res.segments == [[0, 11]]
    assert res.max_change < FAR_VARY_TOLERANCE + 3 * res.noise
    # the same take with a 10 % dimming half way does vary
    dim = [im * (0.9 if k >= 6 else 1.0) for k, im in enumerate(images)]
    res2 = track_far_field(static, mask, [WINDOW], dim, _poses([o] * 12))
    assert res2.varies and [s[0] for s in res2.segments] == [0, 6]


def test_frames_that_see_no_opening_are_interpolated_and_flagged():
    static, mask = static_dome()
    clouds = np.array([1.0, 0.8, 0.6, 0.4])
    pos = [np.array([0.0, 1.5, 0.0])] * 4
    images = [frame(p, c) for p, c in zip(pos, clouds)]

    def blind(origins, dirs, dist):  # a stand in front of the window in frames 1 and 2
        return np.full(len(dist), blind.k in (1, 2))

    class Frames(list):
        def __getitem__(self, k):
            blind.k = k
            return list.__getitem__(self, k)

    blind.k = 0
    res = track_far_field(static, mask, [WINDOW], Frames(images), _poses(pos), occluded=blind)
    assert res.measured.tolist() == [True, False, False, True] and res.flags == ("unseen-frames",)
    assert res.unseen_frames == [1, 2]
    # interpolated linearly between the measured 1.0 and 0.4: the truth's linear ramp
    assert np.abs(res.ratio @ LUMA - clouds).max() < TARGET


def test_a_take_that_never_sees_the_window_is_flagged_never_seen():
    static, mask = static_dome()
    o = np.array([0.0, 1.5, 0.0])
    images = [frame(o, 1.0) for _ in range(3)]
    res = track_far_field(static, mask, [WINDOW], images, _poses([o] * 3),
                          occluded=lambda o_, d, t: np.ones(len(t), bool))
    assert res.flags == ("never-seen",) and not res.varies and not res.measured.any()


@pytest.mark.parametrize("bad", ["poses", "shape"])
def test_bad_input_is_refused(bad):
    from usdibl.errors import CaptureError

    static, mask = static_dome()
    images = [frame(np.array([0.0, 1.5, 0.0]), 1.0)] * 2
    with pytest.raises(CaptureError, match="poses" if bad == "poses" else "mask"):
        if bad == "poses":
            track_far_field(static, mask, [WINDOW], images, _poses([(0, 1.5, 0)]))
        else:
            track_far_field(static, mask[:, :10], [WINDOW], images, _poses([(0, 1.5, 0)] * 2))


def test_texels_the_static_capture_never_saw_do_not_enter_the_ratio_and_take_the_frame():
    """A static dome whose window region above the horizon was filled (pull-push: no capture
    position saw it) with a tenth of the sky: the take sees it (8 of its 12 seen texels); the
    ratio comes from the observed texels alone and the frame's dome takes the frame's radiance
    there."""
    static, mask = static_dome()
    d = latlong_directions(DOME_W, DOME_W // 2, np.float64)
    filled = mask & (d[..., 1] > 0.0)
    wrong = static.copy()
    wrong[filled] *= 0.1
    o = np.array([0.0, 1.5, 0.0])
    clouds = [1.0, 0.6]
    images = [frame(o, c) for c in clouds]
    seen = seen_through_openings(d.reshape(-1, 3), o, [WINDOW], np.pi / 64).reshape(mask.shape)
    assert (seen & filled).sum() > (seen & ~filled).sum() >= 4  # the take sees more filled texels
    res = track_far_field(wrong, mask, [WINDOW], images, _poses([o, o]), observed=~filled, all_domes=True)
    assert np.abs(res.ratio @ LUMA - np.array(clouds)).max() < 0.01
    y = res.domes[1].astype(np.float64) @ LUMA
    y_true = static.astype(np.float64) @ LUMA * 0.6
    under = seen & filled
    assert np.abs(y[under] / y_true[under] - 1).max() < 0.1  # the frame's radiance, not the fill's
    # treated as observed, the fill's texels (a majority, reading 10x the "static") set the ratio
    naive = track_far_field(wrong, mask, [WINDOW], images, _poses([o, o]))
    assert np.all(naive.ratio @ LUMA > 5 * np.array(clouds))


def test_a_far_field_steady_at_another_level_gets_one_dome():
    """An overcast take (the sky at 0.7 of the static capture's throughout): no time samples,
    one dome at the take's level."""
    static, mask = static_dome()
    o = np.array([0.0, 1.5, 0.0])
    images = [frame(o, 0.7) for _ in range(4)]
    res = track_far_field(static, mask, [WINDOW], images, _poses([o] * 4))
    assert not res.varies and res.domes == {} and res.steady_dome is not None
    assert abs(mean_radiance(res.steady_dome, mask) / (0.7 * mean_radiance(static, mask)) - 1) < 0.01
    same = track_far_field(static, mask, [WINDOW], [frame(o, 1.0) for _ in range(4)], _poses([o] * 4))
    assert same.steady_dome is None  # at the static level: the static dome stays


def test_a_static_dome_off_per_texel_does_not_hide_a_dimming_from_a_fixed_probe():
    # the static dome off the frames by a fixed factor per texel (up to 30 %: the frames and the
    # dome binned differently), seen through the window by a fixed probe in 2 or 12 texels; the
    # sky dims 15 % then 30 %. The texels' spread against the static dome is no frame-to-frame
    # noise (the same in every frame): before, it put the noise at 7-10 % and the bound above
    # 20 %, and the dimming went unsampled.
    static, mask = static_dome()
    biased = (static * (1 + 0.3 * np.random.default_rng(0).uniform(-1, 1, mask.shape))[..., None]).astype(np.float32)
    o = np.array([0.0, 1.5, 0.0])
    clouds = np.array([1.0, 1.0, 0.85, 0.7])
    for width in (64, 128):
        images = [frame(o, c, width=width) for c in clouds]
        res = track_far_field(biased, mask, [WINDOW], images, _poses([o] * 4), range(1001, 1005))
        assert res.seen.min() >= 2 and res.noise < 0.01, (width, res.noise)
        assert res.varies and res.segments == [[1001, 1002], [1003, 1003], [1004, 1004]], width
        rel = res.ratio @ LUMA / (res.ratio[0] @ LUMA)
        assert np.abs(rel - clouds).max() < 0.01, rel
    # a moving probe sees other texels in each frame: their own deviations move the sums, and
    # the spread against the static dome stays the noise
    pos = [np.array([0.3 * np.sin(k), 1.5, 0.3 * np.cos(k)]) for k in range(4)]
    moving = track_far_field(biased, mask, [WINDOW], [frame(p, 1.0) for p in pos], _poses(pos))
    assert moving.noise > 0.01 and not moving.varies


def test_a_moving_probes_levels_are_solved_over_the_texels_its_frames_share():
    # a moving probe sees a sliding set of 6 texels per frame (2 new each frame); the static dome
    # is off by a fixed factor per texel (up to 25 %: the static capture's point samples), the
    # frames agree with each other (integrated pixels). Each frame's own ratio carries the mean
    # error of the texels it happens to see; the joint solve over the shared texels removes it
    # from frame to frame (the levels relative to the first frame; the common level stays the
    # static dome's).
    from usdibl.spatial.farfield_tracking import _joint_levels

    rng = np.random.default_rng(3)
    levels = np.array([1.0, 1.0, 0.8, 0.6, 0.6, 0.9])
    bias = 1 + 0.25 * rng.uniform(-1, 1, 16)
    weight = rng.uniform(0.5, 2.0, 16)
    kept, own = [], np.zeros((len(levels), 3))
    for k, level in enumerate(levels):
        tex = np.arange(2 * k, 2 * k + 6)
        y = level * bias[tex]
        kept.append((tex, y, weight[tex]))
        own[k] = (y * weight[tex]).sum() / weight[tex].sum()  # the frame's own ratio (grey)
    solved = _joint_levels(own, kept) @ LUMA
    rel_own, rel = (own @ LUMA) / (own[0] @ LUMA), solved / solved[0]
    assert np.abs(rel_own / levels - 1).max() > 0.05, rel_own  # what a per-frame ratio gives
    assert np.abs(rel / levels - 1).max() < 0.02, rel  # 1.7 %: the prior's pull on the new texels
    # a fixed probe (the same texels in every frame) is left as it was
    fixed = [(np.arange(6), lv * bias[:6], weight[:6]) for lv in levels]
    ratio = np.outer(levels, np.ones(3))
    assert np.array_equal(_joint_levels(ratio, fixed), ratio)
