"""The room family (issue 12): the generator's ranges and truth, the matching rule, and the
evaluation harness end to end on a small family (lat-long and mirror-ball members)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.evaluation.family import (AREA_TOLERANCE, CENTRE_TOLERANCE_M, RADIANCE_TOLERANCE, evaluate_member,
                                      match_lights)
from usdibl_samples import room_family as rf
from usdibl_samples.family_scene import (HIT_DISK, HIT_SHAPE, HIT_SPHERE, DiskLight, FamilyRoom, Shape, SphereLight,
                                         light_records)
from usdibl_samples.room import HIT_SURFACE, default_room

SEEDS = range(1, 61)


@pytest.fixture(scope="module")
def specs():
    return {s: rf.room_spec(s) for s in SEEDS}


def test_spec_is_seeded(specs):
    assert rf.room_spec(5) == specs[5]
    assert json.dumps(rf.room_spec(6)) != json.dumps(specs[5])


def test_specs_cover_the_ranges(specs):
    kinds, shapes, mounts, projections, windows = set(), set(), set(), set(), set()
    for s, sp in specs.items():
        sx, sy, sz = sp["size"]
        assert 3.0 <= sx <= 10.0 and 3.0 <= sz <= 10.0 and 2.5 <= sy <= 4.0, s
        assert 1 <= len(sp["lights"]) <= 5 and 0 <= len(sp["windows"]) <= 2, s
        assert 20.0 <= sp["contrast"] <= 1e4, s
        assert 0.5 <= sp["probe"]["spacing"][0] <= 1.5, s
        for l in sp["lights"]:
            assert 0.1 <= l["width"] <= 1.5 and 0.1 <= l["height"] <= 1.5, (s, l)
            if l["mount"] == "hanging":
                assert 0.05 <= l["drop"] <= 0.6, (s, l)
            shapes.add(l["shape"])
            mounts.add(l["mount"])
        kinds.add(sp["far_field"]["kind"])
        projections.add(sp["capture"]["projection"])
        windows.add(len(sp["windows"]))
    assert kinds == set(rf.FAR_FIELD_KINDS)
    assert shapes == {"rect", "disk", "sphere"} and mounts == {"flush", "hanging", "wall"}
    assert projections == {"latlong", "mirrorball"} and windows == {0, 1, 2}


def test_probes_and_test_points_are_clear(specs):
    for s in (1, 2, 4, 11, 13, 17):
        room = rf.build_room(specs[s], texels_per_m=8.0)
        p = np.array([m[:3, 3] for m in rf._poses(specs[s]["probe"])])
        assert room.contains(p, 0.05).all(), s
        tp = rf.test_points(room, specs[s])
        assert "centre" in tp and any(k.startswith("near_") for k in tp), s
        assert room.contains(np.array([v[0] for v in tp.values()]), 0.1).all(), s


def test_seed_zero_is_the_sample_room():
    member, sample = rf.build_room(rf.room_spec(0)), default_room()
    rng = np.random.default_rng(3)
    d = rng.normal(size=(4000, 3))
    o = np.array([0.3, 1.4, -0.2])
    np.testing.assert_array_equal(member.radiance(o, d), sample.radiance(o, d))


def test_extra_primitives_are_traced_exactly():
    base = default_room(texels_per_m=8.0)
    room = FamilyRoom.from_room(
        base, disk_lights=(DiskLight("d", (1.0, 2.5, 1.0), (0, -1, 0), 0.2, (100, 90, 80)),),
        sphere_lights=(SphereLight("s", (-1.0, 2.0, 1.0), 0.1, (50, 60, 70)),),
        shapes=(Shape("c", "cylinder", (0.0, 0.0, -1.0), 0.3, 0.8, (0.4, 0.5, 0.6)),))
    o = np.array([[1.0, 1.0, 1.0], [-1.0, 1.0, 1.0], [0.0, 1.5, -1.0], [1.0, 2.9, 1.0], [1.19, 1.0, 1.0]])
    d = np.array([[0, 1.0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, -1.0, 0], [0, 1.0, 0]])
    hit = room.trace(o, d)
    assert hit.kind.tolist()[:3] == [HIT_DISK, HIT_SPHERE, HIT_SHAPE]
    np.testing.assert_allclose(hit.distance[:3], [1.5, 0.9, 0.7], atol=1e-12)
    L = room.radiance(o, d)
    np.testing.assert_allclose(L[:3], [[100, 90, 80], [50, 60, 70], [0.4, 0.5, 0.6]], rtol=1e-6)
    assert hit.kind[3] == HIT_SURFACE  # the disk emits downwards only: from above it is not seen
    assert hit.kind[4] == HIT_DISK  # 1 cm inside the rim
    assert not room.contains([[0.1, 0.5, -1.0]])[0] and room.contains([[0.5, 0.5, -1.0]])[0]


def test_light_records_power_and_shares():
    room = rf.build_room(rf.room_spec(17), texels_per_m=8.0)
    recs = light_records(room)
    assert len(recs) == 5 and {r["shape"] for r in recs} == {"rect", "disk", "sphere"}
    assert sum(r["energy_share"] for r in recs) == pytest.approx(1.0)
    for r in recs:
        area = r["width"] * r["height"] if r["shape"] == "rect" else (
            np.pi * r["radius"] ** 2 if r["shape"] == "disk" else 4 * np.pi * r["radius"] ** 2)
        assert r["area"] == pytest.approx(area) and r["power"] == pytest.approx(np.pi * r["luminance"] * area)


def _light(name, centre=(0.0, 2.9, 0.0), normal=(0.0, -1.0, 0.0), area=0.36, y=1000.0, share=0.5, shape="rect"):
    return {"name": name, "shape": shape, "centre": list(centre), "normal": list(normal), "area": area,
            "luminance": y, "radiance": [y, y, y], "power": np.pi * y * area, "energy_share": share}


def test_matching_rule_tolerances():
    true = [_light("a", share=0.995), _light("b", centre=(2.0, 2.9, 0.0), share=0.005)]
    assert match_lights(true, [_light("x")])["recall"] == 1.0  # b carries < 1 %: not counted
    tilt = np.radians(11.0)
    misses = [_light("x", centre=(CENTRE_TOLERANCE_M + 0.01, 2.9, 0.0)),
              _light("x", normal=(np.sin(tilt), -np.cos(tilt), 0.0)),
              _light("x", area=0.36 * (1 + AREA_TOLERANCE + 0.02)),
              _light("x", y=1000.0 * (1 - RADIANCE_TOLERANCE - 0.02))]
    for m in misses:
        r = match_lights(true, [m])
        assert r["recall"] == 0.0 and r["precision"] == 0.0 and r["unmatched_power_share"] == 1.0
    near = _light("x", centre=(0.04, 2.9, 0.0), area=0.36 * 1.2, y=1000.0 * 0.87)
    ghost = _light("g", centre=(0.0, 3.5, 0.0), area=0.36, y=1000.0 / 3)  # a third of near's power / 1.2
    r = match_lights(true, [near, ghost])
    assert r["recall"] == 1.0 and r["precision"] == 0.5
    p_near, p_ghost = np.pi * 870.0 * 0.432, np.pi * 1000.0 / 3 * 0.36
    assert r["unmatched_power_share"] == pytest.approx(p_ghost / (p_near + p_ghost))


def test_truth_usd_matches_the_oracle(tmp_path):
    """Disk and sphere lights, shapes and the generated walls in truth.usda: usdibl_hydra's
    irradiance from the USD agrees with the oracle's."""
    from usdibl.evaluation.irradiance import relative_luminance_error, stage_irradiance, truth_irradiance

    rf.make_member(tmp_path / "m", 1, res=16, supersample=1, views=0, texels_per_m=16.0)
    room, truth = rf.load_member(tmp_path / "m")
    assert {l["shape"] for l in truth["all_lights"]} == {"rect", "disk", "sphere"} and truth["shapes"]
    names = [k for k in truth["test_points"] if k.startswith("near_") or k == "centre"][:3]
    pts = np.array([truth["test_points"][k]["position"] for k in names])
    Ea = truth_irradiance(room, pts, width=256)
    Eb = stage_irradiance(tmp_path / "m" / "truth.usda", pts, spp=1024)
    err = relative_luminance_error(Ea.mean(axis=1), Eb.mean(axis=1))
    assert np.all(err < 0.08), dict(zip(names, err))


# the small family (make test): a window room onto a courtyard (lat-long, 2 lights), a room without
# windows (lat-long, one large flush panel), a mirror-ball room with five lights and a room with an
# overcast window and a wall sphere; all without ordinary frames (fast) at 64 px
FAMILY = (8, 7, 13, 3)
TARGETS = ("lights_found", "unmatched_power", "irradiance_error", "single_probe_ratio")

#: (seed, target) the default stage meets on this small family at 64 px (measured with the whole
#: test on HEAD 9dfc8b5 at 16:45, docs/spatial_family.md; unchanged on the fourth session's c86a03d); every other pair is a strict xfail with
#: its reason below (the geometry fit and the light extraction changed during the session: re-measure)
MEETS = frozenset({(7, "lights_found"), (7, "unmatched_power"), (7, "single_probe_ratio"),
                   (13, "unmatched_power"), (13, "single_probe_ratio"),
                   # seed 8 since the stereo furniture points (geom/stereo.py, fifth session, HB):
                   # near_light_0 34.4 -> 9.7 %, every point under 10 % (measured at 22:55)
                   (8, "irradiance_error"), (8, "single_probe_ratio")})

#: why a room misses the targets it misses at this test's size (each failing point's cause from
#: usdibl.evaluation.family.point_cause)
WHY = {
    8: "at 64 px seed 8's room box is right since the probe-image sweep (x min and z min moved 0.43 and 0.83 m "
       "in, were 0.5 - 0.8 m too large) and its courtyard window is cut (far field 5.3 %), but its flush panel "
       "(74 % of the energy) is extracted 7.7 cm off and split into two rects, and the hanging sphere as a rect "
       "0.47 m off (measured at 20:30, fourth session); its irradiance targets are met since the stereo "
       "furniture points (near_light_0 34 -> 9.7 %, fifth session), its light targets not",
    7: "seed 7 (one large flush rect, found): at 64 px no furniture fitted (at 128 px the stereo points fit it "
       "and the room meets every target), so 0.3 m over box 0 the floor is seen 0.89 m below instead of the "
       "cabinet top 0.30 m below (14 %; the single probe there: 728 %; fifth session, cd3167a); the other "
       "eight points within 10 %",
    13: "mirror ball at 64 px: the hanging disk light_4 (2 % of the energy) is not found; near_light_1 19 %, "
        "corner_2 51 % (other geometry: wall_xneg), over boxes 0 and 1 12 % (no furniture fitted: the floor "
        "seen 0.97 m below), centre 13 %, corner_0 10 % (fifth session, cd3167a)",
    3: "seed 3's wall sphere (all the energy) is extracted as a rect 1 cm off with 57 % of its area off and "
       "32 % off in radiance (near_light_0 44 %, corner_0 28 %, over_shape_0 24 %), and at 64 px its overcast "
       "window is not cut (far field 100 % off; fifth session, cd3167a)",
}

#: the windows the stage cuts at 64 px (none on HEAD 9dfc8b5: seed 8's fitted wall_xpos was 12 cm and seed
#: 3's 24 cm outside the true wall; seed 8's cut again since the probe-image sweep of the unsure room sides,
#: geom/face_sweep.py, 04fd21e)
WINDOWS_CUT: frozenset = frozenset({8})


@pytest.fixture(scope="module")
def small_family(tmp_path_factory):
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    work = tmp_path_factory.mktemp("family")
    out = {}
    for s in FAMILY:
        member = work / f"room_{s}"
        rf.make_member(member, s, res=64, texels_per_m=32.0)
        run_spatial(load_capture(member), work / f"spatial_{s}", SpatialSettings())
        out[s] = evaluate_member(member, work / f"spatial_{s}", work / f"eval_{s}", spp=256, width=128)
        out[s]["report"] = json.loads((work / f"spatial_{s}" / "report.json").read_text())
    return out


def test_family_evaluation_reports_every_measure(small_family):
    assert rf.room_spec(13)["capture"]["projection"] == "mirrorball"
    for s, ev in small_family.items():
        lights = ev["lights"]
        assert lights["true_counted"] >= 1 and 0.0 <= lights["recall"] <= 1.0, s
        assert 0.0 <= lights["unmatched_power_share"] <= 1.0, s
        rows = {r["name"]: r for r in ev["irradiance"]["rows"]}
        assert "centre" in rows and any(k.startswith("near_") for k in rows), s
        assert all(np.isfinite(r["spatial_error"]) and np.isfinite(r["single_error"]) for r in rows.values()), s
        # the single probe is right where it was taken (the centre): the harness itself is consistent
        assert rows["centre"]["single_error"] < 0.12, (s, rows["centre"]["single_error"])
        assert set(ev["targets"]) == set(TARGETS)
    assert small_family[8]["far_field"] is not None and small_family[7]["far_field"] is None


def _target_cases():
    for s in FAMILY:
        for t in TARGETS:
            marks = () if (s, t) in MEETS else (pytest.mark.xfail(strict=True, reason=WHY[s]),)
            yield pytest.param(s, t, marks=marks, id=f"seed{s}-{t}")


@pytest.mark.parametrize("seed,target", list(_target_cases()))
def test_family_meets_the_issue_targets(small_family, seed, target):
    assert small_family[seed]["targets"][target], (seed, target, small_family[seed]["lights"])


@pytest.mark.parametrize("seed", [pytest.param(s, marks=() if s in WINDOWS_CUT else (pytest.mark.xfail(
    strict=True, reason=f"seed {s}'s window is not cut at 64 px: {WHY[s]}"),), id=f"seed{s}") for s in (8, 3)])
def test_window_found_and_far_field_right(small_family, seed):
    """Seed 8's window onto the courtyard and seed 3's onto an overcast sky: found as an opening
    (centre within 25 cm, area within 2x) and the far field through it within 10 %."""
    assert any(o["found"] for o in small_family[seed]["openings"]), small_family[seed]["openings"]
    assert small_family[seed]["far_field"]["mean_error"] < 0.10, small_family[seed]["far_field"]


def test_cli_makes_a_family(tmp_path):
    from usdibl_samples.cli import main

    assert main(["samples", "make", "room-family", "-o", str(tmp_path / "f"), "--seed", "7", "--count", "1",
                 "--res", "16", "--supersample", "1", "--quiet"]) == 0
    index = json.loads((tmp_path / "f" / "family.json").read_text())
    assert [m["seed"] for m in index["members"]] == [7] and "no_window" in index["members"][0]["classes"]
    truth = json.loads((tmp_path / "f" / "room_0007" / "truth.json").read_text())
    assert truth["family"] == rf.room_spec(7) and (tmp_path / "f" / "room_0007" / "capture.json").is_file()


def test_family_report_names_every_room(small_family):
    from usdibl.bench.spatial_family import room_failures, family_markdown, family_summary

    records = [{"seed": s, "classes": rf.room_spec(s)["classes"], "timings": {"focal": 1.0}, "wall_seconds": 2.0,
                "evaluation": ev, "failures": room_failures(ev, rf.room_spec(s))} for s, ev in small_family.items()]
    records.append({"seed": 99, "classes": ["x"], "failed": "VolumeError: too big"})
    summary = family_summary(records)
    n = len(FAMILY)
    assert summary["rooms"] == n + 1 and summary["evaluated"] == n and summary["stage_failed"] == [99]
    met = sum(all(ev["targets"].values()) for ev in small_family.values())
    assert summary["all_targets_met"] == met
    assert summary["distribution"]["recall"]["n"] == n
    md = family_markdown({"summary": summary, "sizes": {"latlong_res": 64, "mirrorball_res": 64, "views": 0,
                                                        "spp": 256, "width": 128},
                          "machine": {}, "quick": True, "seeds": [*FAMILY, 99], "rooms": records}, ["focal"])
    for s in (*FAMILY, 99):
        assert f"| {s} |" in md and f"- seed {s} (" in md
    assert "VolumeError: too big" in md
