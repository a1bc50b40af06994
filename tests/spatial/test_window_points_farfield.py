"""The far field a point by a window sees: directions the static capture never saw through it.

The analytic set of ``test_farfield_tracking`` (a 6 x 3 x 5 m room, a 1.6 x 1.2 m window in the
+X wall, a sky of 200 + 800 max(d_y, 0) nits and a 5000-nit sun behind it). The static dome's
texels above the horizon were never observed (filled, as pull-push fills what no capture
position saw, here with a tenth of the sky); a moving probe's frames see some of them, each
frame others. A point by the window sees all of them, in every frame.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_farfield_tracking import DOME_W, LUMA, WINDOW, _poses, frame, static_dome

from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.spatial import farfield_tracking
from usdibl.spatial.farfield_tracking import pool_unobserved, seen_through_openings, track_far_field


def _unobserved_sky():
    static, mask = static_dome()
    d = latlong_directions(DOME_W, DOME_W // 2, np.float64)
    filled = mask & (d[..., 1] > 0.0)
    wrong = static.copy()
    wrong[filled] *= 0.1
    return static, wrong, mask, filled, d


#: Two positions of a moving probe (1.3 m apart across the window, above its middle), a cloud between them.
POSITIONS = [np.array([0.0, 1.8, -0.6]), np.array([0.6, 1.7, 0.6])]
CLOUDS = [1.0, 0.6]


def _seen(d, mask):
    return [seen_through_openings(d.reshape(-1, 3), o, [WINDOW], np.pi / 64).reshape(mask.shape) for o in POSITIONS]


@pytest.mark.parametrize("pool", [True, False])
def test_what_one_frame_saw_of_the_unobserved_sky_serves_every_frame(monkeypatch, pool):
    static, wrong, mask, filled, d = _unobserved_sky()
    seen = _seen(d, mask)
    only = [s & filled & ~other for s, other in zip(seen, seen[::-1])]
    assert min(o.sum() for o in only) >= 3  # each frame sees unobserved texels the other does not
    monkeypatch.setattr(farfield_tracking, "POOL_UNOBSERVED", pool)
    images = [frame(o, c) for o, c in zip(POSITIONS, CLOUDS)]
    res = track_far_field(wrong, mask, [WINDOW], images, _poses(POSITIONS), observed=~filled, all_domes=True)
    assert res.varies and np.abs(res.ratio @ LUMA - np.array(CLOUDS)).max() < 0.02
    y_true = static.astype(np.float64) @ LUMA
    for k, c in enumerate(CLOUDS):
        y = res.domes[k].astype(np.float64) @ LUMA
        own, other = only[k], only[1 - k]
        assert np.abs(y[own] / (c * y_true[own]) - 1).max() < 0.1  # its own view: either way
        err = np.abs(y[other] / (c * y_true[other]) - 1)
        if pool:   # the other frame's view, at this frame's level
            assert err.max() < 0.1, err.max()
        else:      # the static fill, a tenth of the sky
            assert err.min() > 0.8


def test_pooled_texels_are_the_frames_radiance_over_their_level_and_the_rest_is_refilled():
    static, wrong, mask, filled, d = _unobserved_sky()
    h, w = mask.shape
    idx = np.flatnonzero((filled & (d[..., 2] > 0.2)).reshape(-1))[:5]
    truth = static.reshape(-1, 3)[idx].astype(np.float64)
    ratio = np.array([[1.0, 1.0, 1.0], [0.5, 0.5, 0.5], [2.0, 2.0, 2.0]])
    per_frame = [(idx, truth * 1.0), (idx, truth * 0.5), (idx, truth * 9.0)]
    measured = np.array([True, True, False])  # the third frame's level was interpolated: not used
    dome, new = pool_unobserved(wrong, mask, ~filled, ratio, per_frame, measured)
    assert new.sum() == len(idx)
    np.testing.assert_allclose(dome.reshape(-1, 3)[idx], truth, rtol=1e-6)
    keep = (~filled & mask)
    np.testing.assert_array_equal(dome[keep], wrong[keep])  # observed texels as they were
    assert np.all(dome[~mask] == 0)
    # the unobserved neighbours are filled again from the wider set: nearer the new texels' sky
    # than the static fill (a tenth of it)
    rest = filled & ~new
    y, y_true, y_wrong = (a.astype(np.float64) @ LUMA for a in (dome, static, wrong))
    near = rest & (d[..., 2] > 0.2) & (d[..., 1] > 0.0)
    assert np.median(np.abs(y[near] / y_true[near] - 1)) < np.median(np.abs(y_wrong[near] / y_true[near] - 1))
    # nothing new seen: the static dome unchanged
    same, none = pool_unobserved(wrong, mask, ~filled, ratio, [(np.zeros(0, np.int64), np.zeros((0, 3)))] * 3, measured)
    assert not none.any() and np.array_equal(same, wrong)


def _band(mask, d, top_deg):
    el = np.degrees(np.arcsin(d[..., 1]))
    az = np.degrees(np.arctan2(d[..., 2], d[..., 0]))
    return mask & (el < top_deg) & (el > -15) & (np.abs(az) < 20)


def test_the_fill_keeps_what_was_seen_and_stays_within_it():
    from usdibl.spatial.farfield import fill_unobserved

    static, mask = static_dome()   # sky 200 - 1000 nits and a 5000-nit sun
    d = latlong_directions(DOME_W, DOME_W // 2, np.float64)
    obs = _band(mask, d, 30.0)     # what far probes see through the window: the sun at its top
    y_obs = static[obs].astype(np.float64) @ LUMA
    lin, lg, rm = (fill_unobserved(static, obs, mode=m) for m in ("pull-push", "log", "robust-mean"))
    for img in (lin, lg, rm):
        np.testing.assert_array_equal(img[obs], static[obs].astype(np.float64))
        y = img[~obs] @ LUMA
        assert np.all(np.isfinite(y)) and y.min() >= 0.99 * y_obs.min() and y.max() <= 1.01 * y_obs.max()
    # a geometric mean is never above the arithmetic one: the sun spreads less in the logs
    assert np.all(lg[~obs] @ LUMA <= lin[~obs] @ LUMA * (1 + 1e-6))  # float32 pull-push
    sun_share = lambda img: float(np.mean(img[mask & ~obs] @ LUMA > 2000.0))  # noqa: E731
    assert sun_share(lg) < sun_share(lin) and sun_share(rm) == 0.0
    # the robust mean: one colour, the seen sky's mean without the sun (its texels over 10 x the
    # median), solid-angle weighted
    sky_seen = obs & (static @ LUMA <= 10 * np.median(y_obs))
    assert sky_seen.sum() < obs.sum()  # the sun was left out
    sa = np.broadcast_to(latlong_solid_angles(DOME_W, DOME_W // 2).reshape(DOME_W // 2, -1), mask.shape)
    want = (static[sky_seen] * sa[sky_seen, None]).sum(axis=0) / sa[sky_seen].sum()
    np.testing.assert_allclose(rm[mask & ~obs], np.broadcast_to(want, rm[mask & ~obs].shape), rtol=1e-6)
    # a constant far field is filled exactly every way
    flat = np.where(mask[..., None], np.full(3, 300.0), 0.0)
    for m in ("pull-push", "log", "robust-mean"):
        np.testing.assert_allclose(fill_unobserved(flat, obs, mode=m)[mask], 300.0, rtol=1e-6)
    with pytest.raises(ValueError):
        fill_unobserved(flat, obs, mode="nearest")


def test_a_night_far_field_in_the_noise_fills_finite_and_non_negative():
    from usdibl.spatial.farfield import FILL_LOG_FLOOR, fill_unobserved

    static, mask = static_dome()
    d = latlong_directions(DOME_W, DOME_W // 2, np.float64)
    obs = _band(mask, d, 25.0)
    rng = np.random.default_rng(5)
    night = static * 1e-5 + rng.normal(0.0, 0.004, static.shape)  # 2e-3 - 1e-2 nits under 4e-3 of noise
    out = fill_unobserved(night, obs, mode="log")
    assert np.all(np.isfinite(out)) and np.all(out[~obs] > 0)
    sa = np.broadcast_to(latlong_solid_angles(DOME_W, DOME_W // 2).reshape(DOME_W // 2, -1), mask.shape)[obs]
    level = (night[obs] * sa[:, None]).sum(axis=0) / sa.sum()
    assert np.all(level > 0)
    assert np.all(out[~obs] >= FILL_LOG_FLOOR * level * (1 - 1e-6))
    # every observed mean at or under zero: the linear fill (the log one has no level to floor at)
    neg = -np.abs(night)
    for m in ("log", "robust-mean"):
        np.testing.assert_allclose(fill_unobserved(neg, obs, mode=m), fill_unobserved(neg, obs, mode="pull-push"))
