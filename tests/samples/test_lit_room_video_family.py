"""The seeded family of takes (issue 15): what a take's seed varies, and that the take honours it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.capture.manifest import load_capture

from usdibl_samples.lit_room_video import (BASE_TAKE, FAMILY_CLOUD_END, FAMILY_FRAMES, FAMILY_SIZE, LIGHT_ROLES,
                                           REC709_LUMA, far_field_track, light_states, lit_room_video, take_variant,
                                           video_room)


def test_seed_zero_is_the_take_of_the_tests_and_the_demo():
    v = take_variant(0)
    assert v == BASE_TAKE and v.size == (6.0, 3.0, 5.0) and v.role_map() == LIGHT_ROLES and not v.moving
    room = video_room()
    # the base take's states are the ones the tests always used
    for name, s in light_states(room, 8, v).items():
        ref = light_states(room, 8)[name]
        assert np.array_equal(s["scale"], ref["scale"]) and np.array_equal(s["colour"], ref["colour"])


def test_seeds_vary_what_real_takes_vary_and_are_deterministic():
    vs = [take_variant(s) for s in range(1, 13)]
    assert vs == [take_variant(s) for s in range(1, 13)]
    for v in vs:
        assert sorted(r for _, r in v.roles) == sorted(LIGHT_ROLES.values())   # one light does each thing
        assert all(lo <= x <= hi for x, (lo, hi) in zip(v.size, FAMILY_SIZE))
        assert any(lo <= v.cloud_end <= hi for lo, hi in FAMILY_CLOUD_END) and v.frames in FAMILY_FRAMES
    # across 12 seeds: each light switches in some take, the sky dims and brightens, the probe moves and stays
    assert {dict(v.roles)[n] for v in vs for n in ("key",)} >= {"switch", "dimmer"}
    assert {n for v in vs for n, r in v.roles if r == "switch"} >= {"key", "lamp", "accent"}
    assert min(v.cloud_end for v in vs) < 1 < max(v.cloud_end for v in vs)
    assert {v.moving for v in vs} == {True, False} and len({v.frames for v in vs}) > 1
    assert len({v.size for v in vs}) == len(vs)


def test_a_variant_s_states_follow_its_roles():
    v = take_variant(5)   # key dims, strip changes colour, lamp stays, accent switches
    roles = v.role_map()
    room = video_room(size=v.size)
    st = light_states(room, 6, v)
    by_role = {r: st[n] for n, r in roles.items()}
    assert by_role["switch"]["scale"][3] == 0 and by_role["switch"]["scale"][0] == 1 == by_role["switch"]["scale"][-1]
    assert by_role["dimmer"]["scale"][-1] == pytest.approx(v.dimmer_end)
    colour_light = next(n for n, r in roles.items() if r == "colour")
    base = np.asarray(room.light(colour_light).radiance, np.float64)
    end = by_role["colour"]["colour"][-1]
    assert np.allclose((base * end) @ REC709_LUMA, base @ REC709_LUMA)          # luminance kept
    assert np.allclose(end / end[1], np.asarray(v.colour_target) / v.colour_target[1])
    assert np.all(by_role["constant"]["scale"] == 1) and np.all(by_role["constant"]["colour"] == 1)
    assert far_field_track(6, v.cloud_end)[-1] == pytest.approx(v.cloud_end)


def test_the_take_is_made_in_the_variant_s_room_with_its_probe(tmp_path):
    v = take_variant(3)   # a fixed probe off centre in a 5.76 x 2.8 x 4.81 m room
    _, take = lit_room_video(tmp_path, frames=v.frames, res=32, supersample=1, spatial=False, moving=v.moving,
                             variant=v)
    truth = json.loads((take.parent / "truth.json").read_text())
    assert truth["variant"]["seed"] == 3 and truth["variant"]["size"] == list(v.size)
    assert np.allclose(truth["room"]["max"], [v.size[0] / 2, v.size[1], v.size[2] / 2])
    assert {n: r["role"] for n, r in truth["light_tracks"]["lights"].items()} == v.role_map()
    pos = load_capture(take).probe.world_from_probe()[:, :3, 3]
    assert np.allclose(pos, v.probe)


def test_test_points_keep_their_places_against_the_walls_in_another_room():
    from usdibl.evaluation.irradiance import EVAL_POSITIONS
    from usdibl.evaluation.spatiotemporal import spatiotemporal_positions

    base = spatiotemporal_positions(video_room())
    for name in ("corner", "near_window", "centre"):
        assert np.allclose(base[name][0], EVAL_POSITIONS[name][0]), name
    v = take_variant(2)
    room = video_room(size=v.size)
    pos = spatiotemporal_positions(room)
    lo, hi = room.bounds_min, room.bounds_max
    assert np.allclose(pos["corner"][0], [lo[0] + 0.4, 0.4, hi[2] - 0.4])
    assert pos["near_window"][0][0] == pytest.approx(hi[0] - 0.5)
    assert pos["near_window"][0][2] == pytest.approx(0.1 * v.size[2])      # the window's centre z
