"""Irradiance on a diffuse test object: truth, a USD stage under test, and the comparison.

The evaluation the paper made by eye (its comparison of spatially varying IBL with one light
probe), as numbers: irradiance on the six faces of a small diffuse object (normals +-X, +-Y,
+-Z) at several positions of the synthetic room, from (a) the truth (the room's exact radiance
oracle integrated over the sphere), (b) the spatial stage's ``spatial.usda`` and (c) the
single-probe baseline (:func:`usdibl.evaluation.baselines.single_probe_stage`), both rendered by
``usdibl_hydra`` (which reads only USD).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5 (the comparison with single-probe IBL, by eye).
"""
from __future__ import annotations

import os
import time
from typing import Any, Mapping

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights

__all__ = ["EVAL_POSITIONS", "EVAL_NORMALS", "NORMAL_NAMES", "truth_irradiance", "stage_irradiance",
           "relative_luminance_error", "evaluate_irradiance", "evaluation_table"]

#: name -> (position (m), what it tests); the default room (x [-3, 3], y [0, 3], z [-2.5, 2.5])
EVAL_POSITIONS: dict[str, tuple[tuple[float, float, float], str]] = {
    "centre": ((0.0, 1.5, 0.0), "the room centre (where the single probe was)"),
    "near_key_light": ((-1.2, 2.2, -0.6), "0.8 m below the key light"),
    "corner": ((-2.6, 0.4, 2.1), "floor corner (-X, +Z), 0.4 m from two walls"),
    "near_window": ((2.5, 1.5, 0.5), "0.5 m in front of the window"),
    "near_strip_light": ((1.0, 2.4, 0.9), "0.6 m below the strip light"),
    "by_the_table": ((-1.9, 1.0, -1.0), "beside the table, near the -X wall"),
}
#: the six faces of the diffuse test object
EVAL_NORMALS = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
NORMAL_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")

#: the spatial stage's target against the single probe off centre: at most this error ratio
#: (the paper's claim made a number: a third of the single probe's error)
TARGET_RATIO = 1.0 / 3.0
#: the spatial stage's target everywhere: mean relative irradiance error below this fraction
TARGET_ERROR = 0.10
#: luminance floor (irradiance units) under the truth in a relative error: keeps a face that
#: sees nothing from dividing by zero; far below any face of the room (~0.1 and up)
_Y_FLOOR = 1e-9


def truth_irradiance(room, points: np.ndarray, normals: np.ndarray = EVAL_NORMALS, *, width: int = 1024
                     ) -> np.ndarray:
    """Exact irradiance (P, K, 3) at points for normals, from the room's radiance oracle.

    Notes
    -----
    The full sphere of radiance at each point is evaluated by ``Room.radiance`` at the texel
    centres of a ``width`` x ``width``/2 lat-long and integrated with the exact texel solid
    angles: E = sum L max(0, n . w) dw (no Monte Carlo noise; the discretisation error at
    width 1024 is below 0.3% here).
    """
    from ..probe.latlong import latlong_directions, latlong_solid_angles

    h = width // 2
    d = latlong_directions(width, h, np.float64).reshape(-1, 3)
    sa = np.broadcast_to(latlong_solid_angles(width, h).reshape(h, -1), (h, width)).reshape(-1)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    cosw = np.maximum(d @ n.T, 0.0) * sa[:, None]  # (D, K)
    out = np.zeros((len(pts), len(n), 3))
    for i, p in enumerate(pts):
        L = room.radiance(p[None], d).astype(np.float64)
        out[i] = cosw.T @ L
    return out


def stage_irradiance(stage: str | os.PathLike, points: np.ndarray, normals: np.ndarray = EVAL_NORMALS, *,
                     spp: int = 2048, seed: int = 0, threads: int | None = None) -> np.ndarray:
    """Irradiance (P, K, 3) rendered by usdibl_hydra from a USD stage (reads only USD)."""
    from usdibl_hydra import irradiance_at

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    P = np.repeat(pts, len(n), axis=0)
    N = np.tile(n, (len(pts), 1))
    E = irradiance_at(os.fspath(stage), P, N, spp=spp, seed=seed, threads=threads)
    return np.asarray(E).reshape(len(pts), len(n), 3)


def relative_luminance_error(truth: np.ndarray, estimate: np.ndarray, working_space: str = WORKING_SPACE
                             ) -> np.ndarray:
    """Relative luminance error of ``estimate`` against ``truth`` (RGB in the last axis)."""
    w = luminance_weights(working_space)
    ya, yb = truth @ w, estimate @ w
    return np.abs(yb - ya) / np.maximum(ya, _Y_FLOOR)


def _rows(names, pos, pts, Ea, Eb, Ec, w: np.ndarray, working_space: str) -> list[dict[str, Any]]:
    eb, ec = relative_luminance_error(Ea, Eb, working_space), relative_luminance_error(Ea, Ec, working_space)
    rows = []
    for i, n in enumerate(names):
        rows.append({
            "name": n, "position": pts[i].tolist(), "what": pos[n][1] if len(pos[n]) > 1 else "",
            "truth_Y": (Ea[i] @ w).tolist(), "spatial_Y": (Eb[i] @ w).tolist(),
            "single_Y": (Ec[i] @ w).tolist(),
            "truth_mean_Y": float((Ea[i] @ w).mean()),
            "spatial_error": float(eb[i].mean()), "single_error": float(ec[i].mean()),
            "spatial_error_max": float(eb[i].max()), "single_error_max": float(ec[i].max()),
            "ratio": float(eb[i].mean() / max(ec[i].mean(), 1e-12)),
            "off_centre": n != "centre",
        })
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    off = [r for r in rows if r["off_centre"]]
    return {
        "spatial_mean_error": float(np.mean([r["spatial_error"] for r in rows])),
        "single_mean_error": float(np.mean([r["single_error"] for r in rows])),
        "spatial_worst_position_error": float(max(r["spatial_error"] for r in rows)),
        "worst_ratio_off_centre": float(max((r["ratio"] for r in off), default=float("nan"))),
        "target_ratio_met": bool(all(r["ratio"] <= TARGET_RATIO for r in off)),
        "target_error_met": bool(all(r["spatial_error"] < TARGET_ERROR for r in rows)),
    }


def evaluate_irradiance(room, spatial_stage_path: str | os.PathLike, single_stage_path: str | os.PathLike,
                        positions: Mapping[str, tuple] | None = None, *, spp: int = 2048, width: int = 1024,
                        seed: int = 0, threads: int | None = None, working_space: str = WORKING_SPACE
                        ) -> dict[str, Any]:
    """The evaluation table: per position, truth irradiance and the errors of spatial and single-probe IBL.

    Returns
    -------
    dict
        ``rows``: per position ``name``, ``position``, ``truth_Y`` (luminance irradiance per
        normal), ``truth_mean_Y``, ``spatial_error`` / ``single_error`` (mean over the six
        normals of the relative luminance error), ``spatial_error_max`` / ``single_error_max``,
        ``ratio`` (spatial / single), ``off_centre``; and ``summary``.
    """
    pos = positions or EVAL_POSITIONS
    names = list(pos)
    pts = np.array([pos[n][0] for n in names], dtype=np.float64)
    t = time.perf_counter()
    Ea = truth_irradiance(room, pts, EVAL_NORMALS, width=width)
    t_truth = time.perf_counter() - t
    t = time.perf_counter()
    Eb = stage_irradiance(spatial_stage_path, pts, EVAL_NORMALS, spp=spp, seed=seed, threads=threads)
    t_spatial = time.perf_counter() - t
    t = time.perf_counter()
    Ec = stage_irradiance(single_stage_path, pts, EVAL_NORMALS, spp=spp, seed=seed, threads=threads)
    t_single = time.perf_counter() - t
    rows = _rows(names, pos, pts, Ea, Eb, Ec, luminance_weights(working_space), working_space)
    summary = {**_summary(rows), "spp": spp, "truth_width": width,
               "seconds": {"truth": t_truth, "spatial": t_spatial, "single": t_single}}
    return {"rows": rows, "summary": summary, "normals": list(NORMAL_NAMES)}


def evaluation_table(result: Mapping[str, Any]) -> str:
    """Markdown table of :func:`evaluate_irradiance`'s rows."""
    lines = ["| position | where | truth E (mean of 6 faces, lux-like, Y) | spatial IBL error | single-probe error | "
             "spatial / single |", "| --- | --- | --- | --- | --- | --- |"]
    for r in result["rows"]:
        x, y, z = r["position"]
        lines.append(f"| {r['name']} | ({x:g}, {y:g}, {z:g}) | {r['truth_mean_Y']:.2f} | "
                     f"{100 * r['spatial_error']:.1f} % (max {100 * r['spatial_error_max']:.1f} %) | "
                     f"{100 * r['single_error']:.1f} % (max {100 * r['single_error_max']:.1f} %) | "
                     f"{r['ratio']:.2f} |")
    return "\n".join(lines) + "\n"
