"""One room of the room family evaluated: lights found, light power unexplained, irradiance, far field.

The measurements of issue 12 part 3, for one spatial run on one member of
:mod:`usdibl_samples.room_family` (its truth in ``truth.json`` and the oracle rebuilt from it):

- **light recall and precision** (:func:`match_lights`): a true light that carries at least
  :data:`MIN_ENERGY_SHARE` of the light energy counts as found when an extracted light's
  centre is within :data:`CENTRE_TOLERANCE_M`, its normal within :data:`NORMAL_TOLERANCE_DEG`,
  its area within :data:`AREA_TOLERANCE` and its radiance (luminance) within
  :data:`RADIANCE_TOLERANCE`; precision is the share of extracted lights that match a true light
  of any energy;
- **unmatched light power**: the share of the extracted lights' power (pi Y A) in lights that
  match no true light;
- **irradiance** at the member's test points (centre, near each light, corners, by each window,
  over furniture) against the truth and against one probe at the grid centre
  (:func:`usdibl.evaluation.irradiance.evaluate_irradiance`);
- **far-field error** (:func:`far_field_error`): the stage's far-field texture against the true
  far field over the directions seen through the windows from the grid centre.

The extracted lights are read from the stage (``usdibl.usd.read.read_lights``), as a consumer
sees them.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5 (light
extraction and the comparison with one probe).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights
from .irradiance import EVAL_NORMALS, TARGET_ERROR, TARGET_RATIO, evaluate_irradiance

__all__ = ["MIN_ENERGY_SHARE", "CENTRE_TOLERANCE_M", "NORMAL_TOLERANCE_DEG", "AREA_TOLERANCE",
           "RADIANCE_TOLERANCE", "MAX_UNMATCHED_POWER", "extracted_lights", "match_lights", "far_field_error",
           "single_probe_for_member", "evaluate_member", "member_targets", "opening_matches",
           "OPENING_CENTRE_TOLERANCE_M", "point_geometry", "GEOMETRY_DEPTH_TOLERANCE_M",
           "GEOMETRY_DEPTH_TOLERANCE", "point_cause", "OUTSIDE_SHARE", "MISMATCH_SHARE",
           "point_views", "PAINTED_SHARE"]

#: a true light must carry at least this share of the light energy (the far field excluded) to count
MIN_ENERGY_SHARE = 0.01
#: an extracted light's centre must lie within this distance of the true light's (m)
CENTRE_TOLERANCE_M = 0.05
#: ... its emission direction within this angle of the true one (degrees; spheres have none)
NORMAL_TOLERANCE_DEG = 10.0
#: ... its area within this relative difference (|A / A_true - 1|)
AREA_TOLERANCE = 0.25
#: ... its luminance radiance within this relative difference (|Y / Y_true - 1|)
RADIANCE_TOLERANCE = 0.15
#: the issue's target: at most this share of the extracted light power may match no true light
MAX_UNMATCHED_POWER = 0.05
#: far-field comparison: lat-long width of the directions sampled from the grid centre
_FAR_FIELD_WIDTH = 256
#: a test point's geometry check: the stage's first surface along a direction "differs" from the
#: truth's when the two distances differ by more than this (m; a quarter of the 0.4 m that puts
#: the family's corner points off their walls) ...
GEOMETRY_DEPTH_TOLERANCE_M = 0.1
#: ... and by more than this share of the true distance (far walls: a few per cent of a 5 m
#: reach is the fit's ordinary error, not a missing surface)
GEOMETRY_DEPTH_TOLERANCE = 0.25
#: a test point is "outside the model" when at least this share of its directions leaves the
#: stage's geometry where the truth has a surface (a tenth of the sphere: more than any opening
#: misfit by a few centimetres leaves; in the family's quick run such points had 0.50 - 0.72)
OUTSIDE_SHARE = 0.1
#: ... and "sees other geometry" when, for at least one face of the test object, at least this
#: share of its cosine-weighted view meets a surface the truth does not have there (half: in the
#: quick run of seeds 0, 7, 14, 16, 19, 22 the points 10 % off or more over missing furniture had
#: 0.50 - 0.88, inside a wrong hull 0.94 - 1.0; those whose error is the lights' or the
#: textures' 0.04 - 0.14)
MISMATCH_SHARE = 0.5
#: the stage's room faces (usdibl.spatial.geometry.ROOM_FACE_NAMES): their bounds are the fitted room
_ROOM_FACE_PRIMS = frozenset({"floor", "ceiling", "wall_xneg", "wall_xpos", "wall_zneg", "wall_zpos"})
#: lat-long width of the directions of the geometry check (64: 2048 directions, 5.6 degrees)
_GEOMETRY_WIDTH = 64


def extracted_lights(stage: str | os.PathLike, working_space: str = WORKING_SPACE) -> list[dict[str, Any]]:
    """The stage's area lights as plain records: name, shape, centre, normal, area, radiance, luminance, power."""
    from ..spatial.light import light_from_record
    from ..usd.read import read_lights

    w = luminance_weights(working_space)
    out = []
    for rec in read_lights(stage):
        light = light_from_record(rec)
        rad = np.zeros(3) if light.radiance is None else np.asarray(light.radiance, dtype=np.float64)
        y = float(rad @ w)
        out.append({"name": light.name, "shape": light.shape, "centre": light.centre.tolist(),
                    "normal": light.emission_direction.tolist(), "area": float(light.area),
                    "radiance": rad.tolist(), "luminance": y, "power": float(np.pi * y * light.area)})
    return out


def _errors(true: Mapping[str, Any], ext: Mapping[str, Any]) -> dict[str, float]:
    """How far an extracted light is from a true one, in the four quantities of the matching rule."""
    d = float(np.linalg.norm(np.asarray(ext["centre"]) - np.asarray(true["centre"])))
    if true["shape"] == "sphere" or ext["shape"] == "sphere" or true["normal"] is None:
        angle = 0.0
    else:
        c = float(np.clip(np.dot(ext["normal"], true["normal"]), -1.0, 1.0))
        angle = float(np.degrees(np.arccos(c)))
    area = abs(ext["area"] / max(true["area"], 1e-12) - 1.0)
    radiance = abs(ext["luminance"] / max(true["luminance"], 1e-12) - 1.0)
    return {"centre_m": d, "normal_deg": angle, "area": area, "radiance": radiance}


def _ok(e: Mapping[str, float]) -> bool:
    return (e["centre_m"] <= CENTRE_TOLERANCE_M and e["normal_deg"] <= NORMAL_TOLERANCE_DEG
            and e["area"] <= AREA_TOLERANCE and e["radiance"] <= RADIANCE_TOLERANCE)


def match_lights(true: Sequence[Mapping[str, Any]], extracted: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Recall, precision and unmatched power of ``extracted`` lights against the ``true`` ones.

    Returns
    -------
    dict
        ``recall`` (found / true lights of >= 1 % energy; 1.0 when there are none), ``precision``
        (matching / extracted; nan when none were extracted), ``unmatched_power_share``,
        ``per_light`` (per true light: its share, found, and the errors of the nearest extracted
        light), ``unmatched`` (extracted lights that match nothing, with their nearest true light).
    """
    per, matched_ext = [], set()
    for t in true:
        errs = [(_errors(t, e), j) for j, e in enumerate(extracted)]
        found = [j for e, j in errs if _ok(e)]
        matched_ext.update(found)
        nearest = min(errs, key=lambda ej: ej[0]["centre_m"]) if errs else None
        per.append({"name": t["name"], "shape": t["shape"], "energy_share": t["energy_share"],
                    "counts": t["energy_share"] >= MIN_ENERGY_SHARE, "found": bool(found),
                    "nearest": None if nearest is None else {"light": extracted[nearest[1]]["name"], **nearest[0]}})
    counted = [p for p in per if p["counts"]]
    total = sum(e["power"] for e in extracted)
    unmatched = [e for j, e in enumerate(extracted) if j not in matched_ext]
    near_true = []
    for e in unmatched:
        errs = [(_errors(t, e), t["name"]) for t in true]
        n = min(errs, key=lambda x: x[0]["centre_m"]) if errs else None
        near_true.append({"light": e["name"], "shape": e["shape"], "centre": e["centre"],
                          "power_share": e["power"] / total if total > 0 else 0.0,
                          "nearest_true": None if n is None else {"light": n[1], **n[0]}})
    return {"recall": sum(p["found"] for p in counted) / len(counted) if counted else 1.0,
            "precision": len(matched_ext) / len(extracted) if extracted else float("nan"),
            "true_counted": len(counted), "extracted": len(extracted),
            "unmatched_power_share": sum(e["power"] for e in unmatched) / total if total > 0 else 0.0,
            "per_light": per, "unmatched": near_true}


def far_field_error(room, stage_dir: str | os.PathLike, centre: Sequence[float],
                    working_space: str = WORKING_SPACE, reference_y: float | None = None) -> dict[str, Any] | None:
    """The stage's far field (``textures/farfield.exr``) against the truth, through the windows.

    Notes
    -----
    Directions on a lat-long grid from ``centre`` that leave the true room through a window are
    kept; over them (solid-angle weighted) the relative error of the mean luminance, and the
    median per-direction relative luminance error. With ``reference_y`` (the room's wall
    luminance) also ``error_over_walls``: the mean's error in units of it, the scale that says
    whether a dark far field (night: the truth is about 1e-3 of the walls, under the sensor
    noise) is dark enough for the lighting, where the relative error cannot. None when no
    direction leaves the room (no window) or the stage wrote no far-field texture.
    """
    from usdibl_samples.room import HIT_WINDOW, sample_latlong

    from ..io.images import read_image
    from ..probe.latlong import latlong_directions, latlong_solid_angles

    tex = Path(stage_dir) / "textures" / "farfield.exr"
    if not room.windows or not tex.is_file():
        return None
    w, h = _FAR_FIELD_WIDTH, _FAR_FIELD_WIDTH // 2
    d = latlong_directions(w, h, np.float64).reshape(-1, 3)
    sa = np.broadcast_to(latlong_solid_angles(w, h).reshape(h, -1), (h, w)).reshape(-1)
    hit = room.trace(np.asarray(centre, dtype=np.float64)[None], d)
    sel = hit.kind == HIT_WINDOW
    if not sel.any():
        return None
    lw = luminance_weights(working_space)
    y_true = sample_latlong(room.far_field.image, d[sel]) @ lw
    y_stage = sample_latlong(read_image(tex), d[sel]) @ lw
    wts = sa[sel]
    mean_t, mean_s = float(wts @ y_true / wts.sum()), float(wts @ y_stage / wts.sum())
    rel = np.abs(y_stage - y_true) / np.maximum(np.abs(y_true), 1e-9)
    return {"directions": int(sel.sum()), "solid_angle_sr": float(wts.sum()), "truth_mean_Y": mean_t,
            "stage_mean_Y": mean_s, "mean_error": abs(mean_s - mean_t) / max(mean_t, 1e-9),
            "median_error": float(np.median(rel)),
            "error_over_walls": None if not reference_y else abs(mean_s - mean_t) / float(reference_y)}


#: an opening matches a true window when its centre is within this distance (m) and its area
#: within a factor of two of the window's
OPENING_CENTRE_TOLERANCE_M = 0.25


def opening_matches(room, stage_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Each true window of ``room`` against the openings the stage cut (``report.json``): the
    nearest opening's centre distance and area ratio, ``found`` by the tolerances above; and the
    number of unsure regions the stage flagged (a window it could not decide)."""
    import json

    rep = json.loads((Path(stage_dir) / "report.json").read_text()) if (Path(stage_dir) / "report.json").is_file() \
        else {}
    ops = [o for o in rep.get("openings", []) if "corners" in o]
    unsure = len((rep.get("decisions") or {}).get("unsure_openings") or [])
    out = []
    for w in room.windows:
        r = w.rect
        c = r.origin + 0.5 * r.u + 0.5 * r.v
        area = float(np.linalg.norm(np.cross(r.u, r.v)))
        best = min(ops, key=lambda o: float(np.linalg.norm(np.mean(o["corners"], axis=0) - c)), default=None)
        rec = {"window": w.name, "wall": w.surface, "found": False, "unsure_regions": unsure}
        if best is not None:
            dist = float(np.linalg.norm(np.mean(best["corners"], axis=0) - c))
            ratio = float(best.get("area", 0.0)) / area
            rec.update(distance_m=dist, area_ratio=ratio,
                       found=dist <= OPENING_CENTRE_TOLERANCE_M and 0.5 <= ratio <= 2.0)
        out.append(rec)
    return out


def point_geometry(room, stage: str | os.PathLike, points: np.ndarray, width: int = _GEOMETRY_WIDTH
                   ) -> list[dict[str, Any]]:
    """What the stage's geometry looks like from each test point, against the truth's.

    The stage's irradiance at a point can only be as right as the surfaces it sees from there.
    Over a ``width`` lat-long of directions from each point (solid-angle weighted): the share
    that leaves the stage's geometry where the truth sees a surface (``escaped_share``: only a
    dome or the far field is seen there; a point outside the fitted room sees black where the
    truth has walls; directions through a true window count as open in both), the share
    whose first surface lies at a different distance from the truth's (``depth_mismatch_share``:
    by more than :data:`GEOMETRY_DEPTH_TOLERANCE_M` and :data:`GEOMETRY_DEPTH_TOLERANCE` of the
    true distance: a missing, extra or misplaced surface; directions onto a true light are left
    to the light matching), its largest cosine-weighted share over the six faces of the test
    object (``face_mismatch_share``: what a face's irradiance rests on), the stage mesh that takes the largest
    share of those mismatched directions (``mismatch_mesh``), and the nearest surface along any
    direction in the stage and in the truth (``nearest_stage_m``, ``nearest_truth_m``), and
    whether the point lies within the bounds of the stage's room faces (``inside_fitted_room``;
    None without them).

    The stage is read by ``usdibl_hydra`` (what any renderer sees).
    """
    from usdibl_hydra.scene import load_scene

    from ..probe.latlong import latlong_directions, latlong_solid_angles

    scene = load_scene(os.fspath(stage))
    owner = np.empty(len(scene.tri_mat), dtype=object)
    room_v = []
    for path, (a, b) in scene.prim_tri_slice.items():
        owner[a:b] = path.rsplit("/", 1)[-1]
        if path.rsplit("/", 1)[-1] in _ROOM_FACE_PRIMS:
            v0, v1 = scene.prim_vertex_slice[path]
            room_v.append(scene.vertex_p[v0:v1])
    box = (np.concatenate(room_v).min(axis=0), np.concatenate(room_v).max(axis=0)) if room_v else None
    h = width // 2
    d = latlong_directions(width, h, np.float64).reshape(-1, 3)
    sa = np.broadcast_to(latlong_solid_angles(width, h).reshape(h, -1), (h, width)).reshape(-1)
    sa = sa / sa.sum()
    cosw = np.maximum(d @ EVAL_NORMALS.T, 0.0) * sa[:, None]
    cosw /= cosw.sum(axis=0)
    out = []
    for p in np.asarray(points, dtype=np.float64).reshape(-1, 3):
        rec = _point_view(scene, owner, room, p, d, sa, cosw)
        rec["inside_fitted_room"] = None if box is None else bool(np.all((p > box[0]) & (p < box[1])))
        out.append(rec)
    return out


def _point_view(scene, owner: np.ndarray, room, p: np.ndarray, d: np.ndarray, sa: np.ndarray, cosw: np.ndarray
                ) -> dict[str, Any]:
    """One point of :func:`point_geometry`: the stage's first surfaces against the truth's."""
    from usdibl_samples.family_scene import HIT_DISK, HIT_SPHERE
    from usdibl_samples.room import HIT_LIGHT, HIT_WINDOW

    hs = scene.intersect(np.repeat(p[None], len(d), axis=0), d)
    ht = room.trace(p[None], d)
    t_true = np.where(ht.kind == HIT_WINDOW, np.inf, ht.distance)  # through a window: open in both
    t_stage = np.where(hs.valid, hs.t, np.inf)
    on_light = np.isin(ht.kind, (HIT_LIGHT, HIT_DISK, HIT_SPHERE))  # the lights' business (match_lights)
    fin = np.isfinite(t_stage) & np.isfinite(t_true)
    diff = np.full(len(d), np.inf)
    diff[fin] = np.abs(t_stage[fin] - t_true[fin])
    both_open = ~np.isfinite(t_stage) & ~np.isfinite(t_true)
    bad = ~both_open & ~on_light & (diff > np.maximum(GEOMETRY_DEPTH_TOLERANCE_M, GEOMETRY_DEPTH_TOLERANCE * t_true))
    mesh = None
    tri_bad = bad & (hs.tri >= 0)
    if tri_bad.any():
        names, inv = np.unique(owner[hs.tri[tri_bad]].astype(str), return_inverse=True)
        mesh = str(names[int(np.argmax(np.bincount(inv, weights=sa[tri_bad])))])
    return {"escaped_share": float(sa[~hs.valid & np.isfinite(t_true)].sum()),
            "depth_mismatch_share": float(sa[bad].sum()),
            "face_mismatch_share": float(cosw[bad].sum(axis=0).max()),  # the worst face of the test object
            "mismatch_mesh": mesh, "nearest_stage_m": float(np.min(t_stage)), "nearest_truth_m": float(np.min(t_true))}


#: a point's surface counts as "painted" when at least this share of the capture positions that
#: see it in the stage's model are hidden from it in the truth (half: those samples carry an
#: occluder's radiance the model lacks; in the full-size seeds 1 and 14 such directions carried
#: 65 % of their corner points' error, the directions no probe's view contradicts 0.1 %)
PAINTED_SHARE = 0.5


def point_views(room, stage: str | os.PathLike, points: np.ndarray, probes: np.ndarray,
                width: int = _GEOMETRY_WIDTH) -> list[dict[str, Any]]:
    """What the capture could have told the stage about each test point's surroundings.

    Two shares of the point's sphere (solid-angle weighted, over a ``width`` lat-long): the
    directions leaving through a true window in a direction no capture position in ``probes``
    (K, 3) sees through a true window (``window_unseen_share``: the far field there is the
    dome's fill, nothing was observed), and the directions whose first surface is the truth's
    (within the depth tolerances of :func:`point_geometry`) but which, from at least
    :data:`PAINTED_SHARE` of the capture positions that see that surface point in the stage's
    model, is hidden in the truth (``painted_share``: those positions' samples there carry an
    occluder's radiance that the model lacks, a missing or too small piece of furniture or a
    lamp). A diagnostic: it changes no target.
    """
    from usdibl_hydra.scene import load_scene
    from usdibl_samples.room import HIT_SURFACE, HIT_WINDOW

    from ..probe.latlong import latlong_directions, latlong_solid_angles

    scene = load_scene(os.fspath(stage))
    h = width // 2
    d = latlong_directions(width, h, np.float64).reshape(-1, 3)
    sa = np.broadcast_to(latlong_solid_angles(width, h).reshape(h, -1), (h, width)).reshape(-1)
    sa = sa / sa.sum()
    q = np.asarray(probes, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros(len(d), bool)
    for c in q:
        seen |= room.trace(c[None], d).kind == HIT_WINDOW
    out = []
    for p in np.asarray(points, dtype=np.float64).reshape(-1, 3):
        ht = room.trace(p[None], d)
        hs = scene.intersect(np.repeat(p[None], len(d), axis=0), d)
        same = (hs.valid & (ht.kind == HIT_SURFACE) & (np.abs(hs.t - ht.distance) <=
                np.maximum(GEOMETRY_DEPTH_TOLERANCE_M, GEOMETRY_DEPTH_TOLERANCE * ht.distance)))
        x = hs.p[same] + 1e-3 * hs.ng[same] * np.sign(-np.einsum("ij,ij->i", hs.ng[same], d[same]))[:, None]
        vis = np.zeros(len(x)); hidden = np.zeros(len(x))
        for c in q if len(x) else ():     # no direction sees the truth's surface: nothing painted
            v = x - c
            dist = np.linalg.norm(v, axis=1)
            u = v / np.maximum(dist, 1e-12)[:, None]
            sh = scene.intersect(np.repeat(c[None], len(x), axis=0), u)
            in_model = ~(sh.valid & (sh.t < dist - 0.02))
            vis += in_model
            hidden += in_model & (room.trace(c[None], u).distance < dist - 0.02)
        painted = np.zeros(len(d), bool)
        painted[np.flatnonzero(same)] = (vis > 0) & (hidden >= PAINTED_SHARE * vis)
        out.append({"window_unseen_share": float(sa[(ht.kind == HIT_WINDOW) & ~seen].sum()),
                    "painted_share": float(sa[painted].sum())})
    return out

def point_cause(geometry: Mapping[str, Any] | None) -> str:
    """The likely cause class of a test point's error from :func:`point_geometry`:
    ``outside_model`` (the fitted room does not contain it and much of its sphere leaves the
    model), ``geometry`` (also: directions leaving through a wrong opening) (it sees surfaces the
    truth does not have: missing, extra or misplaced furniture or walls) or ``appearance`` (the
    model's surfaces are where the truth's are: textures, lights, far field, noise)."""
    if not geometry:
        return "unknown"
    if geometry["escaped_share"] >= OUTSIDE_SHARE:
        # inside the fitted room's box the escaping directions leave through a wrong opening
        return "geometry" if geometry.get("inside_fitted_room") else "outside_model"
    if geometry["face_mismatch_share"] >= MISMATCH_SHARE:
        return "geometry"
    return "appearance"


def single_probe_for_member(capture, member_dir: str | os.PathLike, truth: Mapping[str, Any],
                            out_dir: str | os.PathLike) -> Path:
    """The one-probe baseline at the grid centre: the capture's nearest panorama (lat-long), or the
    member's noise-free ``reference/centre_latlong.exr`` at that probe (mirror-ball captures)."""
    from ..usd.spatial_layer import write_single_probe_layer
    from ..usd.stage import Provenance, file_digest, relative_asset_path
    from .baselines import single_probe_stage

    centre = truth["family"]["probe"]["centre"]
    if capture.probe.projection == "latlong":
        return single_probe_stage(capture, out_dir, centre=centre)
    poses = np.asarray(capture.probe.world_from_probe(), dtype=np.float64)
    k = int(np.argmin(np.linalg.norm(poses[:, :3, 3] - np.asarray(centre), axis=1)))
    img = Path(member_dir) / truth["reference_latlong"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "single_probe.usda"
    prov = Provenance(command="usdibl bench spatial-family (single-probe baseline, reference lat-long)",
                      parameters={"frame": int(capture.probe.frames[k]), "position": poses[k, :3, 3].tolist()},
                      inputs={img.name: file_digest(img)})
    pose = np.eye(4)
    pose[:3, 3] = poses[k, :3, 3]
    return write_single_probe_layer(path, relative_asset_path(img, path), pose, prov, up_axis=capture.up_axis,
                                    meters_per_unit=capture.meters_per_unit)


def member_targets(result: Mapping[str, Any]) -> dict[str, bool]:
    """The issue's targets for one room: all lights found, unmatched power < 5 %, irradiance < 10 %
    at every test point, at most a third of the single probe's error off centre."""
    rows = result["irradiance"]["rows"]
    return {"lights_found": result["lights"]["recall"] >= 1.0,
            "unmatched_power": result["lights"]["unmatched_power_share"] < MAX_UNMATCHED_POWER,
            "irradiance_error": all(r["spatial_error"] < TARGET_ERROR for r in rows),
            "single_probe_ratio": all(r["ratio"] <= TARGET_RATIO for r in rows if r["off_centre"])}


def evaluate_member(member_dir: str | os.PathLike, stage_dir: str | os.PathLike, work: str | os.PathLike, *,
                    spp: int = 2048, width: int = 1024, threads: int | None = None,
                    room: Any = None) -> dict[str, Any]:
    """Lights, irradiance and far field of one spatial run (``stage_dir/spatial.usda``) on one member.

    ``room`` is the member's oracle (default: rebuilt from its truth.json by
    :func:`usdibl_samples.room_family.load_member`).
    """
    from usdibl_samples.room_family import load_member

    from ..capture.manifest import load_capture

    t0 = time.perf_counter()
    oracle, truth = load_member(member_dir)
    room = room or oracle
    capture = load_capture(member_dir)
    space = capture.color_space
    stage = Path(stage_dir) / "spatial.usda"
    lights = match_lights(truth["all_lights"], extracted_lights(stage, space))
    single = single_probe_for_member(capture, member_dir, truth, work)
    positions = {k: (tuple(v["position"]), v["what"]) for k, v in truth["test_points"].items()}
    irr = evaluate_irradiance(room, stage, single, positions, spp=spp, width=width, threads=threads,
                              working_space=space)
    geo = point_geometry(room, stage, np.array([r["position"] for r in irr["rows"]]))
    views = point_views(room, stage, np.array([r["position"] for r in irr["rows"]]),
                        np.asarray(capture.probe.world_from_probe(), dtype=np.float64)[:, :3, 3])
    for row, g, v in zip(irr["rows"], geo, views):
        row["geometry"] = {**g, **v}
    ff = far_field_error(room, stage_dir, truth["family"]["probe"]["centre"], space,
                         reference_y=truth["family"].get("wall_luminance"))
    res = {"seed": truth["family"]["seed"], "classes": truth["family"]["classes"], "lights": lights,
           "irradiance": irr, "far_field": ff, "openings": opening_matches(room, stage_dir),
           "evaluation_seconds": time.perf_counter() - t0}
    res["targets"] = member_targets(res)
    return res
