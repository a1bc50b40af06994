"""Per-frame irradiance of the joined spatio-temporal model (issue 15 part 3) against the
interreflecting truth.

The take is :func:`usdibl_samples.lit_room_video.lit_room_video` with ``truth="interreflecting"``
at reduced sizes: a reflectance room path traced by usdibl_hydra (8 paths per pixel, 2x2
sub-pixels: at 1x1 the geometry fit puts the ceiling at 2.07 m), a 2x2x2 static capture (128 x 64
lat-long), a 4-frame fixed-probe video (64 x 32) composed per frame from the per-light and
far-field basis. The module's fixture takes about 3 minutes on the shared 2-vCPU machine. With 4 frames the key light is off in frame 1003 (index 2),
the strip is dimmed to 0.375 there and held at 0.25, the lamp has its target colour from frame
1003 (luminance kept), the accent is constant, and the sky behind the window is at 0.6 in 1003
and 0.4 in 1004. The spatial stage runs with ``surfaces="both"``, the tracker as the demo runs
it; model (a) is the joined model with its reflectance surfaces (the renderer bounces the
changing light), (a') the same with emissive surfaces. Irradiance by usdibl_hydra at 256 paths,
the truth's per-basis irradiance at 4096 paths. The numbers in the comments were measured on
this configuration (docs/reflectance.md has the tables).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.errors import CaptureError

#: frame indices evaluated: before the switch, key off (and mid-ramp, cloud coming), after
FRAMES = (0, 2, 3)
BEFORE, OFF, AFTER = FRAMES
TAKE_FRAMES = 4


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import MODEL_SPP, evaluate_spatiotemporal
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial
    from usdibl.usd.light_tracks import track_lights
    from usdibl_samples.lit_room import write_cg_layer
    from usdibl_samples.lit_room_video import light_states, lit_room_video, video_room

    out = tmp_path_factory.mktemp("spatiotemporal_eval")
    static, take = lit_room_video(out / "take", frames=TAKE_FRAMES, res=64, spatial_res=128, supersample=2,
                                  truth="interreflecting", spp=8)
    sres = run_spatial(load_capture(static), out / "st", SpatialSettings(surfaces="both"), command="test")
    tracking, entry = track_lights(out / "st", take, surfaces="both")
    joined = write_cg_layer(out / "joined_reflectance.usda", entry, sphere=False, variant="reflectance")
    emissive = write_cg_layer(out / "joined_emissive.usda", entry, sphere=False, variant="emissive")
    room = video_room()
    result = evaluate_spatiotemporal(room, light_states(room, TAKE_FRAMES), joined, out / "st" / "spatial.usda",
                                     take, out / "eval", frames=FRAMES, joined_emissive_stage=emissive, spp=MODEL_SPP,
                                     truth_spp=4096)
    return {"result": result, "tracking": tracking, "take": take, "static": static, "joined": joined, "out": out,
            "centres": {light.name: np.asarray(light.centre) for light in sres.lights},
            "texel": float(sres.report["decisions"]["texel_size"]["value"])}


def _row(run, index: int, point: str) -> dict:
    return next(r for r in run["result"]["rows"] if r["index"] == index and r["point"] == point)


def test_truth_sees_the_switch_and_the_walls_dim_with_it(run):
    # the key light off: 12 against 170 below it; the centre and the corner lose half (the walls
    # the key lit are darker too: the emissive truth kept them)
    assert _row(run, OFF, "near_key")["truth_mean_Y"] < 0.1 * _row(run, BEFORE, "near_key")["truth_mean_Y"]
    for p in ("centre", "corner"):
        assert _row(run, OFF, p)["truth_mean_Y"] < 0.75 * _row(run, BEFORE, p)["truth_mean_Y"], p


def test_joined_emissive_equals_static_where_every_tracked_light_is_at_its_base(run):
    for r in run["result"]["rows"]:
        if r["index"] == BEFORE and r["point"] != "near_window":  # the far field is tracked per segment
            assert abs(r["joined_emissive_error"] - r["spatial_error"]) < 0.01, r["point"]


def test_joined_beats_both_baselines_below_the_switched_light_when_it_is_off(run):
    r = _row(run, OFF, "near_key")
    # measured: joined 15 %, static 1424 %, temporal dome 162 % (demo configuration: 15 %,
    # 1343 %, 158 %)
    assert r["joined_error"] < r["spatial_error"] / 10
    assert r["joined_error"] < r["temporal_error"] / 3
    assert r["ratio"] <= 1 / 3


def test_reflectance_surfaces_follow_the_lights_where_emissive_ones_cannot(run):
    # with the key off the walls it lit are darker: the reflectance surfaces re-light from the
    # tracked lights, the emissive ones keep glowing (measured: corner 7 % against 59 %, centre
    # 2 % against 33 %)
    for p in ("corner", "centre"):
        r = _row(run, OFF, p)
        assert r["joined_error"] < r["joined_emissive_error"] / 2, p
        assert r["joined_error"] < 0.15, p


def test_the_window_follows_the_dimming_sky(run):
    # the far field's track (usdibl.spatial.farfield_tracking) follows the cloud in every frame:
    # a texture for 1003 (sky 0.6) and one for 1004 (0.4). Measured: joined 8.5 % and 4.6 %
    # against static 86 % and 64 % (before the frame-to-frame noise: 1003 held 1001's texture,
    # 25 %); the demo configuration (24 frames) 3.8 % against 68 %
    ff = run["tracking"].far_field
    assert ff.varies and [s[0] for s in ff.segments] == [1001, 1003, 1004], ff.segments
    for k in (OFF, AFTER):
        r = _row(run, k, "near_window")
        assert r["changing"]
        assert r["joined_error"] < 0.3 * r["spatial_error"] and r["joined_error"] < r["temporal_error"] / 3, k


def test_the_colour_track_shows_in_rgb(run):
    r = _row(run, AFTER, "near_lamp")
    # the lamp's colour change keeps its luminance; the RGB error of the joined model is well
    # below the static model's (measured 8 % against 37 %, as in the demo configuration)
    assert r["joined_rgb_error"] < 0.6 * r["spatial_rgb_error"]


def test_every_extracted_light_tracks_within_three_percent(run):
    truth = json.loads((run["take"].parent / "truth.json").read_text())
    true_centres = {t["name"]: np.asarray(t["centre"]) for t in truth["lights"]}
    tracks = truth["light_tracks"]["lights"]
    centres = run["centres"]
    seen = set()
    for track in run["tracking"].tracks:
        name = min(true_centres, key=lambda k: float(np.linalg.norm(true_centres[k] - centres[track.name])))
        seen.add(name)
        # the intensity the joined model carries over the take: the time samples where the light
        # varies, its one value where it is steady at another level, else the static model's.
        # A light read only from partly covered pixels gets no steady offset (their level holds
        # the extracted shape's error: the accent, 5 % small and tilted 11 degrees, read 1.068
        # throughout; the flat strip tracks its dimmer within 0.1 % from such pixels)
        authored = (track.scale if track.varies else np.full(track.scale.shape, track.steady_scale)
                    if track.steady_offset else np.ones(track.scale.shape))
        err = float(np.max(np.abs(authored - np.asarray(tracks[name]["scale"]))))
        assert err < 0.03, (track.name, name, err)
        if "partly-covered" not in track.flags:
            assert float(np.max(np.abs(track.scale - np.asarray(tracks[name]["scale"])))) < 0.03, track.name
    assert "key" in seen


def test_target_error_everywhere(run):
    """Issue 15's target, met since the take's ceiling is found by the probe-image sweep (2.98 m, was
    4.55 m at the extreme points), so the lights are snapped flat onto it (the worst point was 15 %
    below the switched-off key with the accent tilted 11 degrees)."""
    assert run["result"]["summary"]["target_error_met"]


def test_target_ratio_where_the_lights_change(run):
    """Issue 15's target (at most a third of the better of (b), (c) where the lights change), met
    since the planar lights' area comes from their pixels' coverage (eighth session; the worst was
    0.47 below the lamp after its colour change, from the static error there: the fitted lamp's area
    and the ceiling it is seated on)."""
    assert run["result"]["summary"]["target_ratio_met"]


def test_the_ratio_in_rgb_where_the_lights_change(run):
    # the same ratio on the worst channel's error (not the metric: a colour change that keeps
    # the luminance is invisible to the luminance error; reported beside it). Measured worst 0.14
    # (below the lamp after its colour change: 5 % against 35 %), 0.02-0.12 elsewhere
    s = run["result"]["summary"]
    assert s["worst_ratio_changing_rgb"] <= 1 / 3 and s["target_ratio_met_rgb"]
    r = _row(run, AFTER, "near_lamp")
    assert r["ratio_rgb"] < r["ratio"]    # the luminance ratio there is the static error's, not the colour's


def _walls(run) -> dict:
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import wall_reflectance_error

    truth = json.loads((run["static"].parent / "truth.json").read_text())
    origins = load_capture(run["static"]).probe.world_from_probe()[:, :3, 3]
    return wall_reflectance_error(run["static"].parent / "truth.usda", run["joined"], origins,
                                  truth["room"]["min"], truth["room"]["max"], rays=2048, footprint_m=run["texel"])


def test_wall_reflectance_is_measured_and_not_wildly_off(run):
    r = _walls(run)
    assert r["rays"] > 300
    # measured: median 16 % per ray (the fit's registration included), signed -4 %; demo
    # configuration 19 %, signed -7 % (docs/reflectance.md)
    assert r["median_abs_error"] < 0.35 and abs(r["median_signed_error"]) < 0.2
    # the estimator's own error: rays whose first hits agree within 5 cm (31 % of them), against
    # the truth averaged over the stage's texel: 10 % median, signed +6 % (E low: the dropped
    # meshes, the mis-sized lights); never better than the per-ray figure by accident
    reg = r["registered_footprint"]
    assert r["registered"]["rays"] > 100 and reg["rays"] == r["registered"]["rays"]
    assert reg["median_abs_error"] < 0.2 and reg["median_abs_error"] <= r["registered"]["median_abs_error"] + 0.02


def test_the_wall_metric_reads_the_truth_against_itself_as_exact(run):
    # the truth as its own reconstruction: every ray registered (first hits 0 m apart), error 0;
    # the footprint mean of a patterned wall is not its point value, so that figure is not 0
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import wall_reflectance_error

    truth = json.loads((run["static"].parent / "truth.json").read_text())
    scene = run["static"].parent / "truth.usda"
    origins = load_capture(run["static"]).probe.world_from_probe()[:, :3, 3]
    r = wall_reflectance_error(scene, scene, origins, truth["room"]["min"], truth["room"]["max"], rays=1024,
                               footprint_m=run["texel"])
    assert r["rays"] > 150 and r["median_abs_error"] == 0.0 and r["p90_abs_error"] == 0.0
    assert r["registered"]["share"] == 1.0 and r["median_hit_distance_m"] < 1e-6
    assert r["registered_footprint"]["p90_abs_error"] > 0.05


def test_the_wall_metric_measures_a_wall_fitted_in_front_of_the_true_one(run, tmp_path):
    # the truth with its +X wall moved 0.25 m into the room (an over-layer): every ray onto that
    # wall is misplaced (its first hit 0.25 / |cos| >= 0.25 m off), the fitted plane's inset reads
    # 0.25 m; the other walls' rays stay registered and exact
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import MISPLACED_M, wall_reflectance_error

    truth = json.loads((run["static"].parent / "truth.json").read_text())
    scene = run["static"].parent / "truth.usda"
    moved = tmp_path / "moved.usda"
    over = "".join(f'over "{n}"\n{{\n' for n in ("Room", "Geometry", "Walls", "wall_xpos"))
    moved.write_text(f"#usda 1.0\n(\n    subLayers = [@{scene.as_posix()}@]\n)\n\n{over}"
                     'double3 xformOp:translate = (-0.25, 0, 0)\nuniform token[] xformOpOrder = ["xformOp:translate"]\n'
                     + "}\n" * 4)
    origins = load_capture(run["static"]).probe.world_from_probe()[:, :3, 3]
    r = wall_reflectance_error(scene, moved, origins, truth["room"]["min"], truth["room"]["max"], rays=1024)
    f = r["faces"]
    assert f["+X"]["rays"] > 50 and f["+X"]["misplaced_share"] == 1.0 and abs(f["+X"]["inset_m"] - 0.25) < 1e-3
    for k in ("-X", "-Z", "+Z"):
        assert f[k]["median_abs_error"] == 0.0 and abs(f[k]["inset_m"]) < 1e-3 and f[k]["misplaced_share"] < 0.1
    assert r["misplaced"]["beyond_m"] == MISPLACED_M and r["placed"]["median_abs_error"] == 0.0
    assert abs(r["misplaced"]["share"] + r["placed"]["share"] - 1.0) < 1e-9
    assert r["misplaced"]["rays"] >= f["+X"]["rays"]


@pytest.mark.xfail(strict=True, reason="issue 15 target: reflectance median error on the walls < 5 % per ray; "
                   "measured 12.4 % (fifth session; registered rays 6.8 %: the fitted walls 10-24 cm off). On the "
                   "true geometry 6.5 %: the irradiance estimate is within 1.6 %, the texel radiance 5.2 % off the "
                   "truth's over the texel: the 128 px panoramas' pixels are 15 cm on the walls (the texel 8.4, the "
                   "pattern 3 cm); against the truth over the pixel's footprint 4.3 % (docs/reflectance.md). Met at "
                   "a real capture's 512 px (the benchmark's size): 2.8 % on this take, every wall fitted within 3 cm")
def test_target_wall_reflectance(run):
    assert _walls(run)["median_abs_error"] < 0.05


def test_the_benchmark_measures_the_walls_at_a_real_capture_size():
    # the take family's benchmark runs the static capture at the room family's full size (512 px,
    # where seed 0's walls read 2.8 % per ray), everything else at the test configuration
    from usdibl.bench.spatial_family import family_sizes
    from usdibl.bench.takes_family import FULL_TAKE_SIZES, TAKE_SIZES

    assert FULL_TAKE_SIZES["spatial_res"] == family_sizes(False)["latlong_res"] == 4 * TAKE_SIZES["spatial_res"]
    assert {k: v for k, v in FULL_TAKE_SIZES.items() if k != "spatial_res"} == \
        {k: v for k, v in TAKE_SIZES.items() if k != "spatial_res"}


def test_the_image_strip_across_the_switch(run):
    import OpenImageIO as oiio

    from usdibl.evaluation.spatiotemporal import spatiotemporal_strip

    out = spatiotemporal_strip(run["take"], run["joined"], run["out"] / "strip.png", FRAMES, res=32, spp=8)
    img = oiio.ImageBuf(out["png"]).get_pixels(oiio.FLOAT)
    # three rows (frames) of three tiles (probe frame, joined, truth), each 16 px high at least
    assert img.shape[0] >= 3 * 16 and img.shape[1] >= 3 * 32 and 0.05 < float(img.mean()) < 0.95
    ratio = {f["frame"]: f["joined_over_truth"] for f in out["frames"]}
    # the joined model's panorama at the strip's viewpoint follows the truth's mean through the switch
    assert all(0.7 < v < 1.3 for v in ratio.values()), ratio


def test_an_emissive_take_has_no_basis(tmp_path):
    from usdibl.evaluation.spatiotemporal import basis_truth_irradiance
    from usdibl_samples.lit_room_video import lit_room_video

    _, take = lit_room_video(tmp_path, frames=1, res=32, supersample=1, spatial=False)
    with pytest.raises(CaptureError, match="basis"):
        basis_truth_irradiance(take, np.zeros((1, 3)))


def test_temporal_dome_needs_latlong_frames(tmp_path):
    from usdibl.capture.manifest import load_capture
    from usdibl.evaluation.spatiotemporal import single_probe_frame_stage
    from usdibl_samples.lit_room_video import lit_room_video

    _, take = lit_room_video(tmp_path, frames=1, res=32, supersample=1, spatial=False, projection="mirrorball")
    with pytest.raises(CaptureError, match="lat-long"):
        single_probe_frame_stage(load_capture(take), 0, tmp_path / "eval")


def test_an_emissive_take_is_measured_against_the_room_oracle(tmp_path):
    # the emissive take's truth.usda rendered by usdibl_hydra as both "models": the oracle's
    # exact integration and the path tracer agree (the evaluation's emissive path end to end)
    from usdibl.evaluation.spatiotemporal import evaluate_spatiotemporal
    from usdibl_samples.lit_room_video import light_states, lit_room_video, video_room

    _, take = lit_room_video(tmp_path / "take", frames=1, res=32, supersample=1, spatial=False)
    room = video_room()
    scene = take.parent / "truth.usda"
    res = evaluate_spatiotemporal(room, light_states(room, 1), scene, scene, take, tmp_path / "eval", spp=256,
                                  width=256)
    rows = {r["point"]: r for r in res["rows"]}
    assert set(rows) >= {"near_key", "near_strip", "corner", "near_window", "centre"}
    for name, r in rows.items():
        assert r["joined_error"] < 0.1 and r["joined_error"] == r["spatial_error"], (name, r["joined_error"])
        assert not r["changing"]
