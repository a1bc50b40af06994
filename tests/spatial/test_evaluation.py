"""The evaluation the paper made by eye, as numbers (small sizes; full sizes: usdibl bench spatial).

Irradiance on a diffuse test object (six faces) at several positions of the synthetic room:
(a) truth (the radiance oracle integrated over the sphere), (b) the spatial stage's
``spatial.usda`` rendered by usdibl_hydra, (c) traditional IBL, one dome from the panorama
nearest the room centre. Target: (b) at most a third of (c)'s error off centre, and under 10 %
mean irradiance error everywhere; the same for a capture without ordinary frames; a glossy
sphere's appearance; geometry and wall texture error.
"""
from __future__ import annotations

import numpy as np
import pytest

import usdibl  # noqa: F401
from usdibl.capture.colour import luminance_weights
from usdibl.evaluation import (EVAL_POSITIONS, evaluate_irradiance, evaluation_table, geometry_error, glossy_appearance,
                               single_probe_stage, stage_irradiance, truth_irradiance, wall_texture_error)


@pytest.fixture(scope="module")
def shared(spatial_shared):
    """(capture, spatial.usda, base folder): the run tests/spatial/conftest.py makes once."""
    return spatial_shared


@pytest.fixture(scope="module")
def room():
    from usdibl_samples.room import default_room

    return default_room()


@pytest.fixture(scope="module")
def single(shared):
    from usdibl.capture.manifest import load_capture

    cap, _, base = shared
    return single_probe_stage(load_capture(cap), base / "single")


def _check_table(result, label):
    table = evaluation_table(result)
    print(f"\n{label}\n{table}")
    rows = {r["name"]: r for r in result["rows"]}
    assert set(rows) == set(EVAL_POSITIONS)
    for r in result["rows"]:
        assert r["spatial_error"] < 0.10, (r["name"], r["spatial_error"])
        if r["off_centre"]:
            assert r["ratio"] <= 1.0 / 3.0, (r["name"], r["ratio"])
    assert result["summary"]["target_ratio_met"] and result["summary"]["target_error_met"]
    return table


def test_truth_integration_agrees_with_truth_usda_rendered(shared, room):
    cap = shared[0]
    pts = np.array([EVAL_POSITIONS["near_key_light"][0], EVAL_POSITIONS["corner"][0]])
    w = luminance_weights()
    a = truth_irradiance(room, pts, width=1024) @ w
    b = stage_irradiance(cap / "truth.usda", pts, spp=4096) @ w
    assert np.allclose(a, b, rtol=0.04, atol=0.05)


def test_spatial_ibl_meets_the_target_against_single_probe_ibl(shared, room, single, tmp_path):
    _, root, _ = shared
    res = evaluate_irradiance(room, root, single, spp=2048, width=1024)
    table = _check_table(res, "spatial IBL vs single probe (small capture)")
    (tmp_path / "evaluation.md").write_text(table)
    # near the lights and in the corner the single probe is off by tens of per cent or more
    rows = {r["name"]: r for r in res["rows"]}
    assert rows["near_key_light"]["single_error"] > 0.3 and rows["corner"]["single_error"] > 1.0


def test_spatial_ibl_without_ordinary_frames_meets_the_target(spatial_no_frames, room, single):
    _, root = spatial_no_frames
    res = evaluate_irradiance(room, root, single, spp=2048, width=1024)
    assert _check_table(res, "no ordinary frames: geometry from the focal volume alone")


def test_a_glossy_sphere_looks_right_under_spatial_ibl(shared, single, tmp_path):
    cap, root, _ = shared
    g = glossy_appearance(cap / "truth.usda", root, single, tmp_path, res=40, spp=48)
    assert g["pixels"] > 500
    assert g["spatial_pixel_error"] < 0.15 and g["spatial_mean_error"] < 0.05
    assert g["spatial_pixel_error"] <= g["single_pixel_error"] / 3.0


def test_geometry_and_wall_texture_errors_are_small(shared, room):
    _, root, _ = shared
    ge = geometry_error(room, root, samples=5000)
    assert ge["reconstructed_to_truth"]["median_m"] < 0.01
    assert ge["reconstructed_to_truth"]["p90_m"] < 0.03
    assert ge["truth_to_reconstructed"]["median_m"] < 0.05  # the furniture is the weak part
    we = wall_texture_error(room, root, spacing=0.15)
    assert we["median"] < 0.05 and we["p90"] < 0.15
    for name, s in we["surfaces"].items():
        assert s["mean_radiance_error"] < 0.05, name


def test_the_no_frames_copy_drops_the_cameras_and_keeps_the_panoramas(tmp_path):
    from usdibl_samples import captures

    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation import no_frames_copy

    cap = captures.spatial(tmp_path / "cap", grid=(2, 2, 2), res=32, supersample=1, cameras=2,
                           camera_size=(40, 30, 31.25))
    cap_dir = cap if cap.is_dir() else cap.parent
    full = load_capture(cap_dir)
    copy = load_capture(no_frames_copy(cap_dir, tmp_path / "elsewhere" / "nf"))
    assert len(full.cameras) == 2 and copy.cameras == ()
    assert [p.resolve() for p in copy.probe.images] == [p.resolve() for p in full.probe.images]
    assert len(copy.probe.images) == 8
