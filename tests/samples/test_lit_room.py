"""The lit room (usdibl_samples.lit_room): a truth with reflectance and interreflection."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import usdibl  # noqa: F401

#: small enough to make in a few seconds: 2 x 2 x 2 probes, 32 x 16, 16 paths per pixel
RES, SPP = 32, 16


@pytest.fixture(scope="module")
def lit(tmp_path_factory) -> Path:
    from usdibl_samples.lit_room import lit_room

    out = tmp_path_factory.mktemp("lit_room")
    lit_room(out, res=RES, spp=SPP, seed=0)
    return out


def test_the_capture_loads_and_the_truth_holds_the_albedos(lit):
    from usdibl.capture.manifest import load_capture
    from usdibl_samples.lit_room import STRIPE_ALBEDOS, default_lit_room

    cap = load_capture(lit)
    assert cap.probe.projection == "latlong" and len(cap.probe.frames) == 8
    truth = json.loads((lit / "truth.json").read_text())
    room = default_lit_room()
    assert [s["name"] for s in truth["surfaces"]] == [s.name for s in room.surfaces]
    for rec, s in zip(truth["surfaces"], room.surfaces):
        assert rec["albedo"] == list(s.albedo) and np.allclose(rec["normal"], s.normal)
        # every normal points into the room (towards its centre)
        centre = 0.5 * (np.asarray(room.lo) + np.asarray(room.hi))
        assert np.dot(s.normal, centre - np.asarray(s.origin)) > 0
    striped = [r for r in truth["surfaces"] if r["stripes"]]
    assert len(striped) == 1 and striped[0]["stripe_albedos"] == list(STRIPE_ALBEDOS)
    assert [lt["radiance"] for lt in truth["lights"]] == [list(lt.radiance) for lt in room.lights]
    poses = [np.asarray(p["world_from_probe"]) for p in json.loads((lit / "capture.json").read_text())["probe"]["poses"]]
    assert np.allclose(poses[0][:3, 3], [-0.5, 0.8, -0.5]) and np.allclose(poses[-1][:3, 3], [0.5, 1.8, 0.5])


def test_the_panoramas_see_the_lights_and_the_walls_reflect_what_they_receive(lit):
    """A pixel on a light reads its radiance; a wall pixel reads albedo / pi x the irradiance
    usdibl_hydra's irradiance probe finds there (an independent estimator: the truth includes
    the interreflection a renderer computes)."""
    from usdibl.capture.frames import read_image
    from usdibl_hydra import irradiance_at
    from usdibl_samples.lit_room import default_lit_room, latlong_dirs

    room = default_lit_room()
    pano = read_image(lit / "probe" / "probe.1001.exr").astype(np.float64)
    h, w = pano.shape[:2]
    p = np.array([-0.5, 0.8, -0.5])
    dirs = latlong_dirs(w, 1)[:, :, 0]
    # light a: the pixel whose direction points nearest its centre
    a = room.lights[0]
    to = np.asarray(a.centre) - p
    j, i = np.unravel_index(np.argmax(dirs @ (to / np.linalg.norm(to))), (h, w))
    assert np.allclose(pano[j, i], a.radiance, rtol=0.02), pano[j, i]
    # the -Z wall (albedo 0.5) straight ahead of the probe: rows around the horizon, column of -Z
    wall = room.surface("wall_nz")
    rows = np.arange(h // 2 - 2, h // 2 + 2)
    cols = np.array([0, w - 1])   # lon = +-pi: the first and last columns look along -Z
    d = dirs[np.ix_(rows, cols)].reshape(-1, 3)
    t = (wall.origin[2] - p[2]) / d[:, 2]
    x = p + t[:, None] * d
    n = np.broadcast_to(wall.normal, x.shape)
    e = irradiance_at(str(lit / "truth.usda"), x + 1e-3 * n, n, spp=512, max_depth=12, seed=2)
    expect = np.asarray(wall.albedo) / np.pi * e
    got = pano[np.ix_(rows, cols)].reshape(-1, 3)
    ratio = got.sum(axis=0) / expect.sum(axis=0)
    assert np.all(np.abs(ratio - 1) < 0.08), ratio   # 16 paths per pixel against 512 per probe


def test_samples_make_lit_room_writes_a_capture(tmp_path, capsys):
    from usdibl.cli.app import main

    out = tmp_path / "lr"
    assert main(["samples", "make", "lit-room", "-o", str(out), "--res", "16", "--grid", "1"]) == 0
    assert (out / "capture.json").is_file() and (out / "truth.usda").is_file()
    assert len(list((out / "probe").glob("probe.*.exr"))) == 1
    assert (out / "textures" / "wall_pz_albedo.exr").is_file()
