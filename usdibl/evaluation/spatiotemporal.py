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

against the truth: the room's radiance oracle with the frame's light states
(:func:`frame_truth_room`), integrated exactly by :func:`.irradiance.truth_irradiance`.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 6 (future work:
lighting that varies in space and time together).
"""
from __future__ import annotations

import dataclasses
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
           "rgb_error", "evaluate_spatiotemporal", "spatiotemporal_table"]

#: How far below (along its emission) each light its test point sits (m): the distance of
#: :data:`.irradiance.EVAL_POSITIONS`' "near_key_light" (0.8 m below the key light).
BELOW_LIGHT_M = 0.8
#: A light state counts as changed (its test point is "where the lights change") when its
#: scale or a colour ratio differs from the base by more than this: the tracker's tolerance
#: (:data:`usdibl.spatial.light_tracking.VARY_TOLERANCE`, 1 %).
CHANGE_TOLERANCE = 0.01
#: Luminance floor under the truth in a relative error (as :mod:`.irradiance`'s).
_Y_FLOOR = 1e-9


def spatiotemporal_positions(room) -> dict[str, tuple[tuple[float, float, float], str]]:
    """Test points: ``BELOW_LIGHT_M`` below each of the room's lights, the floor corner and the centre.

    ``room`` is a :class:`usdibl_samples.room.Room` (or anything with ``lights`` carrying
    ``name``, ``centre``, ``x_axis``, ``y_axis``); the corner and centre are those of
    :data:`.irradiance.EVAL_POSITIONS`.
    """
    out: dict[str, tuple[tuple[float, float, float], str]] = {}
    for light in room.lights:
        emit = -np.cross(np.asarray(light.x_axis, np.float64), np.asarray(light.y_axis, np.float64))
        p = np.asarray(light.centre, np.float64) + BELOW_LIGHT_M * emit
        out[f"near_{light.name}"] = (tuple(float(v) for v in p), f"{BELOW_LIGHT_M:g} m below {light.name}")
    for name in ("corner", "centre"):
        out[name] = EVAL_POSITIONS[name]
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


def _stage_E(stage: str | os.PathLike, pts: np.ndarray, t: float | None, spp: int, seed: int,
             threads: int | None) -> np.ndarray:
    from usdibl_hydra import irradiance_at

    n = EVAL_NORMALS
    E = irradiance_at(os.fspath(stage), np.repeat(pts, len(n), axis=0), np.tile(n, (len(pts), 1)), time=t,
                      spp=spp, seed=seed, threads=threads)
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


def _frame_rows(names, Ea, Es, changed: set[str], frame: int, k: int, ws: str) -> list[dict[str, Any]]:
    err = {key: relative_luminance_error(Ea, E, ws).mean(axis=1) for key, E in Es.items()}
    rgb = {key: rgb_error(Ea, E, ws).mean(axis=1) for key, E in Es.items()}
    w = luminance_weights(ws)
    rows = []
    for i, n in enumerate(names):
        a, b, c = (float(err[key][i]) for key in ("joined", "spatial", "temporal"))
        rows.append({"frame": frame, "index": k, "point": n, "truth_mean_Y": float((Ea[i] @ w).mean()),
                     "joined_error": a, "spatial_error": b, "temporal_error": c,
                     **{f"{key}_rgb_error": float(rgb[key][i]) for key in ("joined", "spatial", "temporal")},
                     "ratio": a / max(min(b, c), 1e-12),
                     "changing": n.startswith("near_") and n[len("near_"):] in changed})
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ch = [r for r in rows if r["changing"]]
    return {"joined_worst_error": float(max(r["joined_error"] for r in rows)),
            "spatial_worst_error": float(max(r["spatial_error"] for r in rows)),
            "temporal_worst_error": float(max(r["temporal_error"] for r in rows)),
            "worst_ratio_changing": float(max((r["ratio"] for r in ch), default=float("nan"))),
            "target_error_met": bool(all(r["joined_error"] < TARGET_ERROR for r in rows)),
            "target_ratio_met": bool(all(r["ratio"] <= TARGET_RATIO for r in ch))}


def evaluate_spatiotemporal(room, states: Mapping[str, Mapping[str, np.ndarray]], joined_stage: str | os.PathLike,
                            spatial_stage: str | os.PathLike, temporal_capture: str | os.PathLike,
                            out_dir: str | os.PathLike, frames: Sequence[int] | None = None,
                            positions: Mapping[str, tuple] | None = None, *, spp: int = 1024, width: int = 512,
                            seed: int = 0, threads: int | None = None, working_space: str = WORKING_SPACE
                            ) -> dict[str, Any]:
    """Per frame and test point, the relative irradiance error of (a) joined, (b) spatial, (c) temporal dome.

    Parameters
    ----------
    room, states
        The truth: the take's base room and its per-light states (``scale`` (F,), ``colour``
        (F, 3)), as :func:`usdibl_samples.lit_room_video.video_room` / ``light_states`` give.
    joined_stage, spatial_stage
        ``spatiotemporal.usda`` (read at each frame's time code) and ``spatial.usda``.
    temporal_capture
        The take's manifest (lat-long frames); baseline (c) domes are written into ``out_dir``.
    frames
        Indices into the take (default every frame); positions default
        :func:`spatiotemporal_positions`.

    Returns
    -------
    dict
        ``rows`` (per frame and point: ``frame``, ``index``, ``point``, ``truth_mean_Y``,
        ``joined_error`` / ``spatial_error`` / ``temporal_error`` (mean over the six faces of
        the relative luminance error), ``ratio`` (joined over the better of the other two),
        ``changing`` (a point below a light whose state differs from the base)), ``summary``.
    """
    from ..capture.manifest import load_capture

    cap = load_capture(temporal_capture)
    pos = positions or spatiotemporal_positions(room)
    names = list(pos)
    pts = np.array([pos[n][0] for n in names], dtype=np.float64)
    ks = list(range(len(cap.probe.frames))) if frames is None else [int(k) for k in frames]
    t0 = time.perf_counter()
    Eb = _stage_E(spatial_stage, pts, None, spp, seed, threads)
    rows: list[dict[str, Any]] = []
    for k in ks:
        frame = int(cap.probe.frames[k])
        Ea = truth_irradiance(frame_truth_room(room, states, k), pts, EVAL_NORMALS, width=width)
        Es = {"joined": _stage_E(joined_stage, pts, float(frame), spp, seed, threads), "spatial": Eb,
              "temporal": _stage_E(single_probe_frame_stage(cap, k, out_dir), pts, None, spp, seed, threads)}
        rows += _frame_rows(names, Ea, Es, _changed(states, k), frame, k, working_space)
    summary = {**_summary(rows), "spp": spp, "truth_width": width, "seconds": time.perf_counter() - t0}
    return {"rows": rows, "summary": summary}


def spatiotemporal_table(result: Mapping[str, Any]) -> str:
    """Markdown table of :func:`evaluate_spatiotemporal`'s rows (``*``: a point where the lights change)."""
    lines = ["| frame | point | truth E (Y, mean of 6 faces) | (a) joined | (b) static spatial | (c) temporal dome | "
             "a / min(b, c) | RGB error a / b / c |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result["rows"]:
        lines.append(f"| {r['frame']} | {r['point']}{' *' if r['changing'] else ''} | {r['truth_mean_Y']:.1f} | "
                     f"{100 * r['joined_error']:.1f} % | {100 * r['spatial_error']:.1f} % | "
                     f"{100 * r['temporal_error']:.1f} % | {r['ratio']:.2f} | {100 * r['joined_rgb_error']:.0f} / "
                     f"{100 * r['spatial_rgb_error']:.0f} / {100 * r['temporal_rgb_error']:.0f} % |")
    return "\n".join(lines) + "\n"
