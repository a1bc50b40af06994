"""Openings by parallax (issue 12 part 2): a window is found whatever is behind it (a sunlit
courtyard, a uniform overcast sky, a night scene), a wall without one is left closed, and a
bright light hung in front of a wall is not taken for a window. Samples are exact radiance
from the room family's oracle along every lat-long direction of a 3 x 3 x 3 probe grid, cast
against the true room box (so what is measured is the detection, not the geometry fit)."""
from __future__ import annotations

import copy
from types import SimpleNamespace

import numpy as np
import pytest

from usdibl.probe.latlong import latlong_directions
from usdibl.spatial.geom.meshes import FACE_DIRS, room_face_mesh
from usdibl.spatial.geometry import SceneGeometry
from usdibl.spatial.reprojection.atlas import build_atlas
from usdibl.spatial.reprojection.caster import Caster
from usdibl.spatial.reprojection import openings as op
from usdibl.spatial.reprojection.openings import detect_openings, direction_footprint, far_source_lights
from usdibl_samples import room_family as rf

W = 64  #: probe lat-long width of the synthetic captures
SEED = 3  #: a 4.5 x 3.5 x 4.7 m room with one 2.1 x 1.5 m window on wall_xpos (overcast)
ST_TOL = 0.06  #: found rectangle within 6 % of the face (about 0.2 - 0.3 m) of the true one


def _capture(spec):
    room = rf.build_room(spec, texels_per_m=16.0)
    d = latlong_directions(W, W // 2, np.float64).reshape(-1, 3)
    probes = rf.probe_positions(spec["probe"])
    o = np.repeat(probes, len(d), axis=0)
    dirs = np.tile(d, (len(probes), 1))
    rad = room.radiance(o, dirs)
    s = np.asarray(spec["size"], float)
    lo, hi = np.array([-s[0] / 2, 0.0, -s[2] / 2]), np.array([s[0] / 2, s[1], s[2] / 2])
    meshes = tuple(room_face_mesh(lo, hi, np.eye(3), f, [], {}) for f in FACE_DIRS)
    geom = SceneGeometry(meshes, room_min=lo, room_max=hi)
    atlases = [build_atlas(m, 0.1) for m in meshes]
    samples = SimpleNamespace(origins=o, dirs=dirs, radiance=rad, frame=np.repeat(np.arange(len(probes)), len(d)))
    return geom, atlases, samples, Caster(atlases, []).cast(o, dirs)


def _true_st(spec):
    (w,) = spec["windows"]
    length = spec["size"][2] if w["wall"] in ("wall_xneg", "wall_xpos") else spec["size"][0]
    h = spec["size"][1]
    return w["wall"], np.array([(w["along"] - w["width"] / 2) / length, (w["along"] + w["width"] / 2) / length,
                                w["bottom"] / h, (w["bottom"] + w["height"]) / h])


def _spec(kind):
    spec = copy.deepcopy(rf.room_spec(SEED))
    wall = spec["windows"][0]["wall"]
    if kind == "courtyard":
        spec["far_field"] = {"kind": "courtyard", "panorama": "courtyard"}
    elif kind == "night":
        spec["far_field"] = {"kind": "night", "panorama": "sunset", "scale": rf.NIGHT_SCALE}
    elif kind == "sun":
        n_out = {"wall_xpos": [1.0, 0, 0], "wall_xneg": [-1.0, 0, 0], "wall_zpos": [0, 0, 1.0],
                 "wall_zneg": [0, 0, -1.0]}[wall]
        d = np.asarray(n_out) * np.cos(np.radians(30)) + np.array([0, np.sin(np.radians(30)), 0])
        spec["far_field"] = {"kind": "sun", "panorama": "courtyard",
                             "sun": {"direction": d.tolist(), "radius_deg": rf.SUN_RADIUS_DEG,
                                     "radiance": [5e4, 4.8e4, 4.4e4], "through": "window_0"}}
    return spec


@pytest.mark.parametrize("kind", ["overcast", "courtyard", "sun", "night"])
def test_window_found_whatever_is_behind_it(kind):
    spec = _spec(kind)
    geom, atlases, samples, hits = _capture(spec)
    found = detect_openings(geom, atlases, [], samples=samples, hits=hits)
    wall, st = _true_st(spec)
    assert list(found.openings) == [wall], (kind, found.openings, found.stats)
    (got,) = found.openings[wall]
    assert np.abs(np.asarray(got) - st).max() < ST_TOL, (kind, got, st)


def test_no_window_no_opening():
    spec = copy.deepcopy(rf.room_spec(SEED))
    spec["windows"] = []
    geom, atlases, samples, hits = _capture(spec)
    found = detect_openings(geom, atlases, [], samples=samples, hits=hits)
    assert found.openings == {} and found.unsure == ()


def test_parallel_rays_have_a_small_direction_footprint():
    rng = np.random.default_rng(1)
    probes = rng.uniform(-1, 1, size=(27, 3))
    sun = np.array([0.5, 0.6, -0.62]) / np.linalg.norm([0.5, 0.6, -0.62])
    par = np.repeat(sun[None], 27 * 20, axis=0) + rng.normal(scale=0.005, size=(540, 3))
    light = np.array([0.0, 2.0, 0.0]) + rng.uniform(-0.1, 0.1, size=(540, 3))  # a 20 cm lamp 1-3 m away
    near = light - np.repeat(probes, 20, axis=0)
    frames = np.repeat(np.arange(27), 20)
    assert direction_footprint(par, frames) < 2.0 < direction_footprint(near, frames)


def test_no_light_no_far_source():
    assert far_source_lights([], [], None, None) == []


def test_a_mirror_panel_is_not_a_window():
    """The window's rectangle made a mirror (reflectance 0.6) onto the room: what it shows moves with
    the probe like the room it reflects (a virtual image a few metres behind the wall), not like
    the far field, so it is not cut (at most flagged unsure)."""
    spec = copy.deepcopy(rf.room_spec(SEED))
    wall, st = _true_st(spec)
    spec["windows"] = []
    geom, atlases, samples, hits = _capture(spec)
    room = rf.build_room(spec, texels_per_m=16.0)
    k = [a.name for a in atlases].index(wall)
    on = (hits.kind == 0) & (hits.target == k)
    p = samples.origins[on] + samples.dirs[on] * hits.distance[on, None]
    s, t = (p[:, 2] + spec["size"][2] / 2) / spec["size"][2], p[:, 1] / spec["size"][1]
    inside = (s > st[0]) & (s < st[1]) & (t > st[2]) & (t < st[3])
    n = np.array([-1.0, 0.0, 0.0])  # wall_xpos, facing into the room
    d = samples.dirs[on][inside]
    refl = d - 2.0 * (d @ n)[:, None] * n
    idx = np.nonzero(on)[0][inside]
    samples.radiance[idx] = 0.6 * room.radiance(p[inside] + 1e-4 * n, refl)
    found = detect_openings(geom, atlases, [], samples=samples, hits=hits)
    assert wall not in found.openings, (found.openings, found.stats)


def test_a_window_onto_a_dark_night_is_cut_and_flagged():
    """A night 1e-6 of the sunset panorama (room_family's NIGHT_SCALE is 3e-3): every sample through
    the pane is under DARK_SHARE of the walls, so its parallax says nothing; the dark, texture-poor
    rectangle inside the wall is cut as an opening within ST_TOL of the true window and flagged
    ``window_or_dark_panel`` (a night window or a dark panel: the light through it is the same)."""
    spec = _spec("night")
    spec["far_field"]["scale"] = 1e-6
    geom, atlases, samples, hits = _capture(spec)
    found = detect_openings(geom, atlases, [], samples=samples, hits=hits)
    wall, st = _true_st(spec)
    assert list(found.openings) == [wall], (found.openings, found.stats)
    (got,) = found.openings[wall]
    assert np.abs(np.asarray(got) - st).max() < ST_TOL, (got, st)
    assert [u["kind"] for u in found.unsure] == ["window_or_dark_panel"]
    assert found.unsure[0]["mesh"] == wall



def test_a_dark_shadow_reaching_the_floor_is_not_a_window():
    """The room without its window, a 1.5 x 1.2 m black patch on wall_xpos from the floor up (a
    furniture shadow in a room without interreflection): dark like a night window, but it touches
    the wall's edge, so it is neither cut nor flagged; the same patch raised 1 m inside the wall is."""
    spec = copy.deepcopy(rf.room_spec(SEED))
    spec["windows"] = []
    geom, atlases, samples, hits = _capture(spec)
    lit = samples.radiance.copy()
    k = [a.name for a in atlases].index("wall_xpos")
    on = (hits.kind == 0) & (hits.target == k)
    p = samples.origins[on] + samples.dirs[on] * hits.distance[on, None]
    for bottom, cut in ((0.0, False), (1.0, True)):
        patch = (p[:, 1] >= bottom) & (p[:, 1] < bottom + 1.2) & (np.abs(p[:, 2]) < 0.75)
        samples.radiance = lit.copy()
        samples.radiance[np.nonzero(on)[0][patch]] = 0.0
        found = detect_openings(geom, atlases, [], samples=samples, hits=hits)
        assert bool(found.openings) == cut, (bottom, found.openings)
        assert [u["kind"] for u in found.unsure] == (["window_or_dark_panel"] if cut else []), found.unsure


# Windows at their true size whatever is behind them (seventh session): a night window (cut as a
# dark pane) and a window onto the bundled studio panorama (cut by parallax).
#: The found window's area within this share of the true one (the family's other windows at full
#: size: 0.95 - 1.12; the night windows were 0.63 - 0.69 with the one-cell inset)...
AREA_TOL = 0.08
#: ...and each edge within this share of its face (2 %: 9 cm on the 4.7 m wall, 7 cm of its height).
EDGE_TOL = 0.02


def _area(st):
    return (st[1] - st[0]) * (st[3] - st[2])


def _found(spec):
    geom, atlases, samples, hits = _capture(spec)
    found = detect_openings(geom, atlases, [], samples=samples, hits=hits)
    wall, st = _true_st(spec)
    assert list(found.openings) == [wall], (found.openings, found.stats)
    (got,) = found.openings[wall]
    return np.asarray(got), st, found


def test_a_night_window_is_cut_at_its_true_size(monkeypatch):
    """The night 1e-6 of the sunset panorama (every sample through it under DARK_SHARE): the dark
    pane's edges are where the lit wall's samples end, not a cell inside its cells' rectangle."""
    spec = _spec("night")
    spec["far_field"]["scale"] = 1e-6
    got, st, found = _found(spec)
    assert abs(_area(got) / _area(st) - 1.0) < AREA_TOL, (got, st)
    assert np.abs(got - st).max() < EDGE_TOL, (got, st)
    assert [u["kind"] for u in found.unsure] == ["window_or_dark_panel"]
    monkeypatch.setattr(op, "PANE_EDGE_FROM_SAMPLES", False)   # the one-cell inset: the window too small
    old, _, _ = _found(spec)
    assert _area(old) / _area(st) < 1.0 - AREA_TOL, (old, st)


@pytest.mark.parametrize("kind", ["studio"])
def test_a_studio_window_is_cut_at_its_true_size(kind):
    """The window onto the bundled studio panorama (a lit interior: near-looking, low contrast)."""
    spec = _spec("overcast")
    spec["far_field"] = {"kind": kind, "panorama": kind}
    got, st, found = _found(spec)
    assert abs(_area(got) / _area(st) - 1.0) < AREA_TOL, (got, st)
    assert np.abs(got - st).max() < 0.04, (got, st)
    assert found.unsure == ()
