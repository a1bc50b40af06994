"""Per-frame irradiance of the joined spatio-temporal model against a time-varying truth.

Issue 15 part 3: during a take whose practical lights change (one switched off and on, one
dimmed, one changing colour), the irradiance on a diffuse test object (six faces, as in
:mod:`.irradiance`) at test points (below each light, a floor corner, the centre), per frame,
from

- (a) the joined model (``spatiotemporal.usda``: the spatial stage with each light's tracked
  intensity and colour as time samples), rendered by ``usdibl_hydra`` at the frame's time code;
- (b) the static spatial model (``spatial.usda``), the same at every frame;
- (c) the temporal dome alone: a single-probe dome from the take's own frame (traditional
  time-varying IBL, one probe, no positions),

against the truth. For the interreflecting take (``truth.json`` ``"truth": "interreflecting"``:
a reflectance scene path traced per basis, each light alone and the far field alone) the truth
irradiance is usdibl_hydra's on each basis layer, combined per frame with the frame's weights
(:func:`basis_truth_irradiance`): light transport is linear. For the emissive take it is the
room's radiance oracle with the frame's light states (:func:`frame_truth_room`), integrated
exactly by :func:`.irradiance.truth_irradiance`.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 6 (future work:
lighting that varies in space and time together).
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights
from ..errors import CaptureError
from .irradiance import EVAL_NORMALS, EVAL_POSITIONS, TARGET_ERROR, TARGET_RATIO, relative_luminance_error, \
    truth_irradiance

__all__ = ["BELOW_LIGHT_M", "spatiotemporal_positions", "frame_truth_room", "single_probe_frame_stage",
           "rgb_error", "basis_truth_irradiance", "evaluate_spatiotemporal", "spatiotemporal_table", "TRUTH_SPP",
           "MODEL_SPP", "wall_reflectance_error", "REGISTERED_M", "MISPLACED_M"]

#: How far below (along its emission) each light its test point sits (m): the distance of
#: :data:`.irradiance.EVAL_POSITIONS`' "near_key_light" (0.8 m below the key light).
BELOW_LIGHT_M = 0.8
#: A light state counts as changed (its test point is "where the lights change") when its
#: scale or a colour ratio differs from the base by more than this: the tracker's tolerance
#: (:data:`usdibl.spatial.light_tracking.VARY_TOLERANCE`, 1 %).
CHANGE_TOLERANCE = 0.01
#: Paths per receiver of the interreflecting truth's per-basis irradiance (usdibl_hydra): the
#: Monte Carlo noise of the combined truth at the test points is measured in docs/reflectance.md.
TRUTH_SPP = 4096
#: Paths per receiver of the models' irradiance (usdibl_hydra): at 256 paths the Monte Carlo
#: noise alone was 4-5 % on a face that sees a light at a grazing angle (0.8 m below the key,
#: the +X face: two 4096-path seeds 84.3 / 85.8, one 1024-path run 79.0; test configuration of
#: docs/reflectance.md), and the mean over six faces of |error| carries it as a bias: the static
#: model's base-state error below the lamp was 8.8 % at 256 paths and 4.0 % at 4096.
MODEL_SPP = 4096
#: Bounces of the truth irradiance (as the take's panoramas: usdibl_samples.lit_room_video.PT_MAX_DEPTH).
TRUTH_MAX_DEPTH = 8
#: Luminance floor under the truth in a relative error (as :mod:`.irradiance`'s).
_Y_FLOOR = 1e-9


def spatiotemporal_positions(room) -> dict[str, tuple[tuple[float, float, float], str]]:
    """Test points: ``BELOW_LIGHT_M`` below each of the room's lights, the floor corner and the centre.

    ``room`` is a :class:`usdibl_samples.room.Room` (or anything with ``lights`` carrying
    ``name``, ``centre``, ``x_axis``, ``y_axis``); the corner, the point 0.5 m in front of the
    window and the centre are those of :data:`.irradiance.EVAL_POSITIONS` in the default
    6 x 3 x 5 m room and keep their places against the walls in another size (``bounds_min``,
    ``bounds_max``: the take family's rooms): the corner 0.4 m from the -X and +Z walls and the
    floor, the window point 0.5 m from the +X wall at the window's z (0.1 of the depth), both
    it and the centre at half the height.
    """
    out: dict[str, tuple[tuple[float, float, float], str]] = {}
    for light in room.lights:
        emit = -np.cross(np.asarray(light.x_axis, np.float64), np.asarray(light.y_axis, np.float64))
        p = np.asarray(light.centre, np.float64) + BELOW_LIGHT_M * emit
        out[f"near_{light.name}"] = (tuple(float(v) for v in p), f"{BELOW_LIGHT_M:g} m below {light.name}")
    lo = np.asarray(getattr(room, "bounds_min", (-3.0, 0.0, -2.5)), np.float64)
    hi = np.asarray(getattr(room, "bounds_max", (3.0, 3.0, 2.5)), np.float64)
    mid = (lo + hi) / 2
    placed = {"corner": (lo[0] + 0.4, lo[1] + 0.4, hi[2] - 0.4),
              "near_window": (hi[0] - 0.5, mid[1], lo[2] + 0.6 * (hi[2] - lo[2])),
              "centre": (mid[0], mid[1], mid[2])}
    for name in ("corner", "near_window", "centre"):
        out[name] = (tuple(round(float(v), 6) + 0.0 for v in placed[name]), EVAL_POSITIONS[name][1])
    return out


def frame_truth_room(room, states: Mapping[str, Mapping[str, np.ndarray]], k: int):
    """The room with frame ``k``'s light states: radiance = base x scale[k] x colour[k].

    ``states`` as :func:`usdibl_samples.lit_room_video.light_states` returns it; a light at
    scale 0 is a black panel (as the take's frames show it), not a transparent one.
    """
    lights = tuple(dataclasses.replace(l, radiance=np.asarray(l.radiance, np.float64) * float(states[l.name]["scale"][k])
                                       * np.asarray(states[l.name]["colour"][k], np.float64)) for l in room.lights)
    return dataclasses.replace(room, lights=lights)


def single_probe_frame_stage(capture, k: int, out_dir: str | os.PathLike) -> Path:
    """Baseline (c): ``out_dir/temporal_dome_<frame>.usda``, one dome from the take's frame ``k``.

    Raises
    ------
    CaptureError
        When the take's frames are not lat-long panoramas.
    """
    from ..usd.spatial_layer import write_single_probe_layer
    from ..usd.stage import Provenance, file_digest, relative_asset_path

    if capture.probe.projection != "latlong":
        raise CaptureError(f"{capture.path}: the temporal-dome baseline needs lat-long frames, "
                           f"got {capture.probe.projection}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frame = int(capture.probe.frames[k])
    img = capture.probe.images[k]
    pose = np.asarray(capture.probe.world_from_probe(), dtype=np.float64)[k]
    path = out / f"temporal_dome_{frame}.usda"
    prov = Provenance(command="usdibl evaluation spatiotemporal (temporal-dome baseline)",
                      parameters={"frame": frame, "position": pose[:3, 3].tolist()},
                      inputs={str(img.name): file_digest(img)})
    return write_single_probe_layer(path, relative_asset_path(img, path), pose, prov, up_axis=capture.up_axis,
                                    meters_per_unit=capture.meters_per_unit)


def basis_truth_irradiance(temporal_capture: str | os.PathLike, points: np.ndarray, *, spp: int = TRUTH_SPP,
                           seed: int = 0, threads: int | None = None) -> dict[str, np.ndarray]:
    """Per basis of an interreflecting take, usdibl_hydra's irradiance (P, K, 3) at the points
    for :data:`.irradiance.EVAL_NORMALS`; frame k's truth is ``sum_b w_b[k] * E_b``
    (``usdibl_samples.lit_room_video.frame_weights``).

    Raises
    ------
    CaptureError
        When the take's ``truth.json`` has no basis (an emissive take).
    """
    from usdibl_hydra import irradiance_at

    root = Path(temporal_capture).parent
    truth = json.loads((root / "truth.json").read_text(encoding="utf-8"))
    if "basis" not in truth:
        raise CaptureError(f"{root / 'truth.json'}: no 'basis' (not an interreflecting take)")
    n = EVAL_NORMALS
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    out = {}
    for i, (name, rel) in enumerate(truth["basis"].items()):
        E = irradiance_at(os.fspath(root / rel), np.repeat(pts, len(n), axis=0), np.tile(n, (len(pts), 1)),
                          spp=spp, seed=seed * 100 + i, max_depth=TRUTH_MAX_DEPTH, threads=threads)
        out[name] = np.asarray(E, np.float64).reshape(len(pts), len(n), 3)
    return out


def _truth_source(room, states, temporal_capture, pts, width: int, truth_spp: int, seed: int, threads: int | None):
    """A function k -> truth irradiance (P, K, 3) of frame k, and the far field's scale per frame."""
    root = Path(temporal_capture).parent
    truth = json.loads((root / "truth.json").read_text(encoding="utf-8"))
    if truth.get("truth") != "interreflecting":
        return (lambda k: truth_irradiance(frame_truth_room(room, states, k), pts, EVAL_NORMALS, width=width)), None
    from usdibl_samples.lit_room_video import FAR_FIELD, frame_weights

    basis = basis_truth_irradiance(temporal_capture, pts, spp=truth_spp, seed=seed + 1, threads=threads)
    w = frame_weights(truth)
    return (lambda k: sum(w[b][k] * E for b, E in basis.items())), w[FAR_FIELD][:, 0]


def _stage_E(stage: str | os.PathLike, pts: np.ndarray, t: float | None, spp: int, seed: int,
             threads: int | None) -> np.ndarray:
    from usdibl_hydra import irradiance_at

    n = EVAL_NORMALS
    E = irradiance_at(os.fspath(stage), np.repeat(pts, len(n), axis=0), np.tile(n, (len(pts), 1)), time=t,
                      spp=spp, seed=seed, max_depth=TRUTH_MAX_DEPTH, threads=threads)  # the truth's bounces
    return np.asarray(E, dtype=np.float64).reshape(len(pts), len(n), 3)


def _changed(states: Mapping[str, Mapping[str, np.ndarray]], k: int) -> set[str]:
    return {name for name, s in states.items()
            if abs(float(s["scale"][k]) - 1.0) > CHANGE_TOLERANCE
            or float(np.max(np.abs(np.asarray(s["colour"][k]) - 1.0))) > CHANGE_TOLERANCE}


def rgb_error(truth: np.ndarray, estimate: np.ndarray, working_space: str = WORKING_SPACE) -> np.ndarray:
    """Worst channel's error over the truth's luminance: max_c |E_c - T_c| / Y(T) (RGB in the last axis).

    The luminance error cannot see a colour change that keeps the luminance (the take's lamp
    does exactly that); this one does, in the same units.
    """
    y = truth @ luminance_weights(working_space)
    return np.max(np.abs(estimate - truth), axis=-1) / np.maximum(y, _Y_FLOOR)


#: The models of a row, in table order: (a) joined, (a') joined with emissive surfaces (when
#: given), (b) static spatial, (c) temporal dome.
MODELS = ("joined", "joined_emissive", "spatial", "temporal")


def _frame_rows(names, Ea, Es, changed: set[str], frame: int, k: int, ws: str) -> list[dict[str, Any]]:
    err = {key: relative_luminance_error(Ea, E, ws).mean(axis=1) for key, E in Es.items()}
    rgb = {key: rgb_error(Ea, E, ws).mean(axis=1) for key, E in Es.items()}
    w = luminance_weights(ws)
    rows = []
    for i, n in enumerate(names):
        a, b, c = (float(err[key][i]) for key in ("joined", "spatial", "temporal"))
        ar, br, cr = (float(rgb[key][i]) for key in ("joined", "spatial", "temporal"))
        rows.append({"frame": frame, "index": k, "point": n, "truth_mean_Y": float((Ea[i] @ w).mean()),
                     **{f"{key}_error": float(err[key][i]) for key in MODELS if key in err},
                     **{f"{key}_rgb_error": float(rgb[key][i]) for key in MODELS if key in rgb},
                     "ratio": a / max(min(b, c), 1e-12), "ratio_rgb": ar / max(min(br, cr), 1e-12),
                     "changing": (n.startswith("near_") and n[len("near_"):] in changed)
                     or (n == "near_window" and "far_field" in changed)})
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ch = [r for r in rows if r["changing"]]
    out = {f"{key}_worst_error": float(max(r[f"{key}_error"] for r in rows)) for key in MODELS
           if f"{key}_error" in rows[0]}
    worst = max(rows, key=lambda r: r["joined_error"])
    worst_ch = max(ch, key=lambda r: r["ratio"], default=None)
    return {**out, "worst_ratio_changing": float(max((r["ratio"] for r in ch), default=float("nan"))),
            "worst_ratio_changing_rgb": float(max((r["ratio_rgb"] for r in ch), default=float("nan"))),
            "worst_joined_at": [worst["frame"], worst["point"]],
            "worst_ratio_at": None if worst_ch is None else [worst_ch["frame"], worst_ch["point"]],
            "target_error_met": bool(all(r["joined_error"] < TARGET_ERROR for r in rows)),
            "target_ratio_met": bool(all(r["ratio"] <= TARGET_RATIO for r in ch)),
            "target_ratio_met_rgb": bool(all(r["ratio_rgb"] <= TARGET_RATIO for r in ch))}


def evaluate_spatiotemporal(room, states: Mapping[str, Mapping[str, np.ndarray]], joined_stage: str | os.PathLike,
                            spatial_stage: str | os.PathLike, temporal_capture: str | os.PathLike,
                            out_dir: str | os.PathLike, frames: Sequence[int] | None = None,
                            positions: Mapping[str, tuple] | None = None, *,
                            joined_emissive_stage: str | os.PathLike | None = None, spp: int = MODEL_SPP,
                            width: int = 512, truth_spp: int = TRUTH_SPP, seed: int = 0, threads: int | None = None,
                            working_space: str = WORKING_SPACE) -> dict[str, Any]:
    """Per frame and test point, the relative irradiance error of (a) joined, (a') joined with
    emissive surfaces, (b) spatial, (c) temporal dome.

    Parameters
    ----------
    room, states
        The take's base room and its per-light states (``scale`` (F,), ``colour`` (F, 3)), as
        :func:`usdibl_samples.lit_room_video.video_room` / ``light_states`` give: the truth of an
        emissive take (an interreflecting take's truth is read from its ``truth.json`` basis).
    joined_stage, spatial_stage
        The joined model (read at each frame's time code; e.g. ``spatiotemporal.usda`` with its
        ``surfaces`` variant at reflectance) and ``spatial.usda``.
    temporal_capture
        The take's manifest (lat-long frames); baseline (c) domes are written into ``out_dir``.
    frames
        Indices into the take (default every frame); positions default
        :func:`spatiotemporal_positions`.
    joined_emissive_stage
        Model (a'): the joined model with emissive surfaces (optional).
    spp, width, truth_spp
        Paths per receiver of the models' irradiance; the emissive truth's lat-long width; the
        interreflecting truth's paths per receiver and basis.

    Returns
    -------
    dict
        ``rows`` (per frame and point: ``frame``, ``index``, ``point``, ``truth_mean_Y``,
        ``<model>_error`` and ``<model>_rgb_error`` per model of :data:`MODELS` evaluated (mean
        over the six faces of the relative luminance error), ``ratio`` ((a) over the better of
        (b) and (c)), ``changing`` (a point below a light whose state differs from the base, or
        before the window when the far field differs)), ``summary``.
    """
    from ..capture.manifest import load_capture

    cap = load_capture(temporal_capture)
    pos = positions or spatiotemporal_positions(room)
    names = list(pos)
    pts = np.array([pos[n][0] for n in names], dtype=np.float64)
    ks = list(range(len(cap.probe.frames))) if frames is None else [int(k) for k in frames]
    t0 = time.perf_counter()
    truth_at, ff_scale = _truth_source(room, states, temporal_capture, pts, width, truth_spp, seed, threads)
    t_truth = time.perf_counter() - t0
    Eb = _stage_E(spatial_stage, pts, None, spp, seed, threads)
    rows: list[dict[str, Any]] = []
    for k in ks:
        frame = int(cap.probe.frames[k])
        Es = {"joined": _stage_E(joined_stage, pts, float(frame), spp, seed, threads), "spatial": Eb,
              "temporal": _stage_E(single_probe_frame_stage(cap, k, out_dir), pts, None, spp, seed, threads)}
        if joined_emissive_stage is not None:
            Es["joined_emissive"] = _stage_E(joined_emissive_stage, pts, float(frame), spp, seed, threads)
        changed = _changed(states, k) | ({"far_field"} if ff_scale is not None
                                         and abs(float(ff_scale[k]) - 1.0) > CHANGE_TOLERANCE else set())
        rows += _frame_rows(names, truth_at(k), Es, changed, frame, k, working_space)
    summary = {**_summary(rows), "spp": spp, "truth_width": width, "truth_spp": truth_spp, "truth_seconds": t_truth,
               "seconds": time.perf_counter() - t0}
    return {"rows": rows, "summary": summary}


def spatiotemporal_table(result: Mapping[str, Any]) -> str:
    """Markdown table of :func:`evaluate_spatiotemporal`'s rows (``*``: a point where the lights change)."""
    keys = [k for k in MODELS if f"{k}_error" in result["rows"][0]]
    label = {"joined": "(a) joined", "joined_emissive": "(a') joined, emissive", "spatial": "(b) static spatial",
             "temporal": "(c) temporal dome"}
    lines = ["| frame | point | truth E (Y, mean of 6 faces) | " + " | ".join(label[k] for k in keys)
             + " | a / min(b, c), luminance / RGB | RGB error " + " / ".join(label[k].split()[0] for k in keys) + " |",
             "| " + " | ".join(["---"] * (len(keys) + 5)) + " |"]
    for r in result["rows"]:
        errs = " | ".join(f"{100 * r[k + '_error']:.1f} %" for k in keys)
        rgbs = " / ".join(f"{100 * r[k + '_rgb_error']:.0f}" for k in keys)
        lines.append(f"| {r['frame']} | {r['point']}{' *' if r['changing'] else ''} | {r['truth_mean_Y']:.1f} | "
                     f"{errs} | {r['ratio']:.2f} / {r.get('ratio_rgb', float('nan')):.2f} | {rgbs} % |")
    return "\n".join(lines) + "\n"


#: The image strip's viewpoint (m): a lat-long away from the take's fixed probe (1.4 m up at the
#: centre), between the key light and the table, where the switched light dominates.
STRIP_VIEW = (-1.5, 1.2, -1.0)


def _latlong_render(stage: str | os.PathLike, position, res: int, t: float | None, spp: int, seed: int,
                    threads: int | None) -> np.ndarray:
    from usdibl_hydra import radiance_along

    from ..probe.latlong import latlong_directions

    d = latlong_directions(res, res // 2, np.float64).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(position, np.float64), d.shape)
    rad = radiance_along(os.fspath(stage), o, d, time=t, spp=spp, seed=seed, max_depth=TRUTH_MAX_DEPTH,
                         threads=threads)
    return np.asarray(rad, np.float64).reshape(res // 2, res, 3)


def spatiotemporal_strip(temporal_capture: str | os.PathLike, joined_stage: str | os.PathLike,
                         out_png: str | os.PathLike, frames: Sequence[int], *, view=STRIP_VIEW, res: int = 128,
                         spp: int = 32, seed: int = 0, threads: int | None = None,
                         working_space: str = WORKING_SPACE) -> dict[str, Any]:
    """An image strip across the take's light changes: one row per frame index of ``frames``,
    columns (1) the probe frame (the input), (2) the joined model rendered by usdibl_hydra as a
    lat-long at ``view`` at the frame's time code, (3) the truth there (the interreflecting
    take's basis layers rendered at ``view``, combined with the frame's weights); one exposure
    for the whole strip, through OCIO (:mod:`usdibl.preview.tone`).

    Returns
    -------
    dict
        ``png`` (the path), ``frames``, ``view``, and per frame ``joined_over_truth`` (the ratio
        of the panoramas' mean luminance) and ``median_abs_error`` (per pixel, luminance).

    Raises
    ------
    CaptureError
        When the take has no basis (an emissive take).
    """
    from usdibl_samples.lit_room_video import frame_weights

    from ..capture.frames import read_image
    from ..capture.manifest import load_capture
    from ..preview.layout import row, stack
    from ..preview.tone import auto_exposure, to_display
    from ..preview.write import write_png

    cap = load_capture(temporal_capture)
    root = Path(temporal_capture).parent
    truth = json.loads((root / "truth.json").read_text(encoding="utf-8"))
    if "basis" not in truth:
        raise CaptureError(f"{root / 'truth.json'}: no 'basis' (not an interreflecting take)")
    basis = {b: _latlong_render(root / rel, view, res, None, spp, seed + 11 * i, threads)
             for i, (b, rel) in enumerate(truth["basis"].items())}
    w = frame_weights(truth)
    y = luminance_weights(working_space)
    tiles, figures = [], []
    for k in frames:
        frame = int(cap.probe.frames[k])
        t = sum(w[b][k] * img for b, img in basis.items())
        a = _latlong_render(joined_stage, view, res, float(frame), spp, seed, threads)
        tiles.append([read_image(cap.probe.images[k])[..., :3], a, t])
        ya, yt = a @ y, t @ y
        figures.append({"frame": frame, "joined_over_truth": float(ya.mean() / max(yt.mean(), _Y_FLOOR)),
                        "median_abs_error": float(np.median(np.abs(ya - yt) / np.maximum(yt, _Y_FLOOR)))})
    exposure = auto_exposure([t[2] for t in tiles], working_space)
    sheet = stack([row([to_display(im, space=working_space, exposure=exposure) for im in r], height=res // 2 * 2)
                   for r in tiles])
    return {"png": str(write_png(out_png, sheet)), "frames": figures, "view": list(view), "res": res, "spp": spp}


#: A hit counts as on a wall when it lies within this distance (m) of one of the room box's four
#: vertical faces (the truth's walls are exactly on them).
WALL_TOLERANCE_M = 0.01
#: A ray counts as *registered* when its first hit in the reconstruction lies within this
#: distance (m) of its first hit in the truth: half the stage's texel (11 cm on the take), so
#: the reconstructed texel it reads covers the true point. On those rays the error is the
#: estimator's (rho = pi L / E); on the others it is mostly the fit's registration against the
#: patterned textures (first hits 4-52 cm apart in the median per wall). Issue 15's target
#: ("reflectance median error under 5 %") is the per-ray figure, ``median_abs_error``.
REGISTERED_M = 0.05
#: A ray's fitted wall counts as *misplaced* when its first hit in the reconstruction lies more
#: than this (m) from the truth's: the take family's split (docs/reflectance.md, seventh
#: session: beyond 15 cm the irradiance at the fitted texel is 13-24 % off, within 5 cm 2-4 %).
MISPLACED_M = 0.15
#: The four walls of the room box: name, axis, which end (0: ``room_lo``, 1: ``room_hi``).
WALL_FACES = (("-X", 0, 0), ("+X", 0, 1), ("-Z", 2, 0), ("+Z", 2, 1))
#: A fitted hit lies on a plane parallel to the true wall when its normal is within about 25
#: degrees of the wall's axis (|n . axis| above this): its offset along the axis is the wall's.
PARALLEL_COS = 0.9


def wall_reflectance_error(true_stage: str | os.PathLike, recon_stage: str | os.PathLike, origins,
                           room_lo, room_hi, *, rays: int = 4096, seed: int = 0,
                           footprint_m: float | None = None) -> dict[str, Any]:
    """Reflectance error on the walls along rays: the albedo usdibl_hydra reads at the first hit
    of each ray in the reconstructed stage (its ``surfaces`` variant at reflectance) against the
    truth's at the first hit of the same ray, for rays from ``origins`` (uniform directions)
    whose true hit lies on a wall of the box ``room_lo``..``room_hi``.

    Returns
    -------
    dict
        ``rays`` (on the walls, hit in both), ``median_abs_error`` (channel mean of
        rho / rho_true - 1, absolute, median over the rays: issue 15's target),
        ``median_signed_error``, ``p90_abs_error``; ``registered``: the same on the rays whose
        first hits lie within :data:`REGISTERED_M` of each other (``rays``, ``share``), and
        ``median_hit_distance_m``. With ``footprint_m`` (the stage's texel size), also
        ``registered_footprint``: the registered rays against the truth's albedo averaged over
        a ``footprint_m`` square around the true hit (4 x 4 points in the wall's plane): a
        reconstructed texel is a mean over that square, the patterned truth is not.
        ``placed`` / ``misplaced``: the rays whose first hits lie within / beyond
        :data:`MISPLACED_M` of each other (``share`` of the rays); ``faces``: per wall of the
        box (:data:`WALL_FACES`) the same figures, the misplaced share and ``inset_m``, the
        median distance by which the fitted plane lies in front of the true wall (inside the
        room: positive) on the rays whose fitted hit is parallel to it (:data:`PARALLEL_COS`).
    """
    from usdibl_hydra.scene import load_scene

    rng = np.random.default_rng(seed)
    o = np.repeat(np.asarray(origins, np.float64).reshape(-1, 3), -(-rays // len(origins)), axis=0)[:rays]
    d = rng.normal(size=(len(o), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lo, hi = np.asarray(room_lo, np.float64), np.asarray(room_hi, np.float64)
    albedo, points, normals = [], [], []
    for path in (true_stage, recon_stage):
        scene = load_scene(os.fspath(path))
        hit = scene.intersect(o, d)
        points.append(np.where(hit.valid[:, None], hit.p, np.nan))
        normals.append(hit.ng)
        rho = np.full((len(o), 3), np.nan)
        for m in np.unique(hit.mat[hit.valid]):
            sel = hit.valid & (hit.mat == m)
            rho[sel] = scene.materials[int(m)].albedo(hit.st[sel])
        if not albedo:
            p = hit.p
            on_wall = hit.valid & ((np.abs(p[:, 0] - lo[0]) < WALL_TOLERANCE_M) | (np.abs(p[:, 0] - hi[0])
                                   < WALL_TOLERANCE_M) | (np.abs(p[:, 2] - lo[2]) < WALL_TOLERANCE_M)
                                   | (np.abs(p[:, 2] - hi[2]) < WALL_TOLERANCE_M))
        albedo.append(rho)
    ok = on_wall & np.all(np.isfinite(albedo[1]), axis=1) & np.all(albedo[0] > 0, axis=1)
    err = (albedo[1][ok] / albedo[0][ok] - 1.0).mean(axis=1)
    gap = np.linalg.norm(points[1][ok] - points[0][ok], axis=1)
    reg = gap < REGISTERED_M
    out = {**_error_figures(err), "median_hit_distance_m": float(np.median(gap)) if len(gap) else float("nan"),
           "registered": {**_error_figures(err[reg]), "share": float(reg.mean()) if len(reg) else 0.0,
                          "within_m": REGISTERED_M}}
    out.update(_by_placement(err, gap, points[0][ok], points[1][ok], normals[1][ok], lo, hi))
    if footprint_m:
        sel = np.flatnonzero(ok)[reg]
        true_mean = _footprint_albedo(load_scene(os.fspath(true_stage)), o[sel], points[0][sel], lo, hi, footprint_m)
        good = np.all(true_mean > 0, axis=1)
        out["registered_footprint"] = {**_error_figures((albedo[1][sel][good] / true_mean[good] - 1.0).mean(axis=1)),
                                       "footprint_m": float(footprint_m)}
    return out


def _by_placement(err: np.ndarray, gap: np.ndarray, p_true: np.ndarray, p_fit: np.ndarray, n_fit: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray) -> dict[str, Any]:
    """The wall figures split by the fit's placement: rays within / beyond :data:`MISPLACED_M`,
    and per wall of the box its rays' error, misplaced share and the fitted plane's inset."""
    far = gap > MISPLACED_M
    n = max(len(err), 1)
    out: dict[str, Any] = {"placed": {**_error_figures(err[~far]), "share": float((~far).sum() / n)},
                           "misplaced": {**_error_figures(err[far]), "share": float(far.sum() / n),
                                         "beyond_m": MISPLACED_M}, "faces": {}}
    for name, axis, end in WALL_FACES:
        wall = (lo, hi)[end][axis]
        on = np.abs(p_true[:, axis] - wall) < WALL_TOLERANCE_M
        inward = 1.0 if end == 0 else -1.0
        par = on & (np.abs(n_fit[:, axis]) > PARALLEL_COS)
        inset = inward * (p_fit[par, axis] - wall)
        out["faces"][name] = {**_error_figures(err[on]), "misplaced_share": float(far[on].mean()) if on.any() else 0.0,
                              "inset_m": float(np.median(inset)) if len(inset) else float("nan"),
                              "parallel_rays": int(par.sum())}
    return out


def _footprint_albedo(scene, o: np.ndarray, p: np.ndarray, lo: np.ndarray, hi: np.ndarray, size: float,
                      k: int = 4) -> np.ndarray:
    """The truth's albedo averaged over a ``size`` square (k x k points) in the wall plane at
    each hit ``p`` (the box face it lies on: x or z constant), read along rays from ``o``."""
    on_x = np.minimum(np.abs(p[:, 0] - lo[0]), np.abs(p[:, 0] - hi[0])) < WALL_TOLERANCE_M
    g = ((np.arange(k) + 0.5) / k - 0.5) * size
    acc, n = np.zeros((len(p), 3)), np.zeros(len(p))
    for a in g:
        for b in g:
            q = p + np.where(on_x[:, None], [0.0, a, b], [a, b, 0.0])
            d = q - o
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            hit = scene.intersect(o, d)
            for m in np.unique(hit.mat[hit.valid]):
                s = hit.valid & (hit.mat == m)
                acc[s] += scene.materials[int(m)].albedo(hit.st[s])
                n[s] += 1
    return acc / np.maximum(n, 1)[:, None]

def _error_figures(err: np.ndarray) -> dict[str, Any]:
    if not len(err):
        return {"rays": 0, "median_abs_error": float("nan"), "median_signed_error": float("nan"),
                "p90_abs_error": float("nan")}
    return {"rays": int(len(err)), "median_abs_error": float(np.median(np.abs(err))),
            "median_signed_error": float(np.median(err)), "p90_abs_error": float(np.percentile(np.abs(err), 90))}
