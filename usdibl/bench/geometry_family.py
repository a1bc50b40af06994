"""The room-box fit on the room family, alone (issue 12: boxes metres off in 7 of 24 rooms).

``bench_geometry_family(out_dir, quick=True, count=24, seed=0)`` renders (or reuses, from
``cache``) the seeded members of :mod:`usdibl_samples.room_family`, runs only the spatial
stage's phases up to geometry (samples, focal volume and lights, point cloud) once per room and
caches what the geometry fit reads (the point cloud, the focal volume, the probe positions and
the extracted lights) as ``inputs_NNNN.pkl``; then :func:`usdibl.spatial.geom.fit.fit_geometry`
runs on each, and every face of the fitted room box is compared with the true box: its offset
(m, positive = the fitted face lies outside the true room), and for a face more than
:data:`WRONG_FACE_M` off, what the points that put it there are (SfM or depth from focus,
near an extracted light, beyond a window, brighter than the walls).

Writes ``geometry-family.json`` and ``geometry-family.md`` into ``out_dir``. Nothing is tuned
here: the fit runs with the stage's defaults.
"""
from __future__ import annotations

import logging
import os
import pickle
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import UsdiblError

__all__ = ["bench_geometry_family", "geometry_inputs", "fit_member", "true_box", "face_errors", "fitted_face_errors", "face_culprits",
           "geometry_summary", "geometry_markdown", "FACES", "WRONG_FACE_M"]

log = logging.getLogger(__name__)

#: The room faces in world terms: (name, world axis, side).
FACES = (("floor", 1, 0), ("ceiling", 1, 1), ("xneg", 0, 0), ("xpos", 0, 1), ("zneg", 2, 0), ("zpos", 2, 1))
#: A face this far from the true one is wrong (m): twice the stage's default geometry tolerance
#: (5 cm), so that depth-from-focus noise on a right face is not counted.
WRONG_FACE_M = 0.10
#: A point "near a light" lies within this of an extracted light's centre plus its half size, m.
NEAR_LIGHT_M = 0.3
#: A point is "bright" when its radiance is this many times the room's median point luminance.
BRIGHT_FACTOR = 10.0
#: The cache format; bump when what inputs_NNNN.pkl holds changes.
CACHE_VERSION = 2


def true_box(spec: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The true room box (world): floor at y = 0, centred on x = z = 0 (room_family's frame)."""
    sx, sy, sz = (float(v) for v in spec["size"])
    return np.array([-sx / 2, 0.0, -sz / 2]), np.array([sx / 2, sy, sz / 2])


def fitted_face_errors(world_from_room, lo_room, hi_room, tlo: np.ndarray, thi: np.ndarray) -> dict[str, float]:
    """Signed offset (m, + outside the true room) of each fitted room face from the true one,
    measured along the room axis at the centre of the true face: a small yaw of the fitted frame
    does not count as a face error (a bounding box of the rotated box would count it)."""
    r = np.asarray(world_from_room, dtype=np.float64)
    lo_r, hi_r = np.asarray(lo_room, float), np.asarray(hi_room, float)
    centre = 0.5 * (tlo + thi)
    out: dict[str, float] = {}
    for a in range(3):
        w = int(np.argmax(np.abs(r[:, a])))
        sign = 1.0 if r[w, a] > 0 else -1.0
        for side in (0, 1):
            wside = side if sign > 0 else 1 - side
            c = centre.copy()
            c[w] = thi[w] if wside else tlo[w]
            true_off = float(c @ r[:, a])
            fit_off = float(hi_r[a] if side else lo_r[a])
            name = next(n for n, ax, sd in FACES if ax == w and sd == wside)
            out[name] = fit_off - true_off if side else true_off - fit_off
    return {n: out[n] for n, _, _ in FACES}


def _world_bounds(world_from_room, lo_room, hi_room) -> tuple[np.ndarray, np.ndarray]:
    """World bounding box of the fitted room box (for the culprit points near each face)."""
    r = np.asarray(world_from_room, dtype=np.float64)
    lo_r, hi_r = np.asarray(lo_room, float), np.asarray(hi_room, float)
    corners = np.array([[(lo_r, hi_r)[(k >> a) & 1][a] for a in range(3)] for k in range(8)]) @ r.T
    return corners.min(axis=0), corners.max(axis=0)


def face_errors(flo: np.ndarray, fhi: np.ndarray, tlo: np.ndarray, thi: np.ndarray) -> dict[str, float]:
    """Signed offset of each fitted face from the true one, m (positive: outside the true room)."""
    out = {}
    for name, axis, side in FACES:
        out[name] = float(fhi[axis] - thi[axis]) if side else float(tlo[axis] - flo[axis])
    return out


def _window_beyond(p: np.ndarray, spec: Mapping[str, Any], tlo: np.ndarray, thi: np.ndarray) -> np.ndarray:
    """Points outside the true room behind one of its windows (seen through it)."""
    out = np.zeros(len(p), bool)
    walls = {"wall_xneg": (0, 0), "wall_xpos": (0, 1), "wall_zneg": (2, 0), "wall_zpos": (2, 1)}
    for w in spec.get("windows", []):
        axis, side = walls[w["wall"]]
        out |= p[:, axis] > thi[axis] if side else p[:, axis] < tlo[axis]
    return out


def face_culprits(p: np.ndarray, source: np.ndarray, lum: np.ndarray, face: tuple[str, int, int], flo: np.ndarray,
                  fhi: np.ndarray, tlo: np.ndarray, thi: np.ndarray, spec: Mapping[str, Any],
                  lights: Sequence[Mapping[str, Any]], tol: float) -> dict[str, Any]:
    """What the points that hold a wrong face where it is are: those within ``2 tol`` of the
    fitted face's plane (world), by source, nearness to an extracted light, brightness and
    whether they lie beyond a true window."""
    _, axis, side = face
    off = fhi[axis] if side else flo[axis]
    on = np.abs(p[:, axis] - off) <= 2 * tol
    n = int(on.sum())
    rec: dict[str, Any] = {"points": n}
    if not n:
        return rec
    q = p[on]
    near = np.zeros(n, bool)
    for lt in lights:
        c = np.asarray(lt["centre"], float)
        near |= np.linalg.norm(q - c, axis=1) <= NEAR_LIGHT_M + 0.5 * float(lt.get("size", 0.0))
    med = float(np.median(lum[lum > 0])) if np.any(lum > 0) else 0.0
    outside = np.any((q < tlo - tol) | (q > thi + tol), axis=1)
    rec.update(focal=int(np.sum(source[on] == 1)), sfm=int(np.sum(source[on] == 0)), near_light=int(near.sum()),
               bright=int(np.sum(lum[on] > BRIGHT_FACTOR * med)), outside_true_room=int(outside.sum()),
               beyond_window_wall=int(np.sum(_window_beyond(q, spec, tlo, thi) & outside)))
    return rec


def geometry_inputs(seed: int, cache: Path, sz: Mapping[str, Any]) -> dict[str, Any]:
    """The geometry fit's inputs for member ``seed``: rendered and run once, then read from
    ``cache/inputs_NNNN.pkl``."""
    path = cache / f"inputs_{seed:04d}.pkl"
    if path.exists():
        with open(path, "rb") as f:
            data = pickle.load(f)
        if data.get("version") == CACHE_VERSION:
            return data
    from usdibl_samples.room_family import make_member, room_spec

    from ..capture.manifest import load_capture
    from ..spatial.spatial_stage import (
        EditedInputs,
        SpatialSettings,
        lights_phase,
        point_cloud_phase,
        samples_phase,
        volume_phase,
    )

    spec = room_spec(seed)
    res = sz["mirrorball_res"] if spec["capture"]["projection"] == "mirrorball" else sz["latlong_res"]
    member = cache / f"room_{seed:04d}"
    t = time.perf_counter()
    if not (member / "capture.json").exists():
        make_member(member, seed, res=res, views=sz["views"], camera_size=sz["camera_size"])
    capture = load_capture(member)
    settings = SpatialSettings()
    sp = samples_phase(capture, settings)
    vol = volume_phase(capture, sp.samples, settings, EditedInputs())
    lp = lights_phase(vol, EditedInputs())
    pc = point_cloud_phase(capture, sp.samples, vol.volume, settings, cache / f".sfm_{seed:04d}")
    from ..spatial.geom.face_sweep import probe_views

    probes = np.asarray(capture.probe.world_from_probe(), float)[:, :3, 3]
    smp = sp.samples   # the probe images, as the stage passes them (spatial_stage.geometry_phase)
    views = probe_views(smp.origins, smp.dirs, smp.radiance, smp.frame, working_space=settings.working_space,
                        frame_positions=probes)
    lights = [{"centre": np.asarray(lt.centre, float).tolist(), "size": float(max(lt.width, lt.height)),
               "shape": lt.shape} for lt in lp.lights]
    data = {"version": CACHE_VERSION, "seed": seed, "spec": spec, "res": res, "cloud": pc.cloud,
            "volume": vol.volume, "lights": lights, "probes": probes, "views": views,
            "up": (0.0, 1.0, 0.0) if capture.up_axis == "Y" else (0.0, 0.0, 1.0),
            "seconds": time.perf_counter() - t}
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        pickle.dump(data, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return data


def fit_member(data: Mapping[str, Any], **fit_kwargs: Any) -> dict[str, Any]:
    """Fit the geometry on one member's cached inputs; the per-face errors and their culprits."""
    from ..spatial.geom.fit import fit_geometry

    spec, cloud = data["spec"], data["cloud"]
    t = time.perf_counter()
    rec: dict[str, Any] = {"seed": data["seed"], "size": spec["size"], "classes": spec["classes"]}
    try:
        g = fit_geometry(cloud, up=data["up"], volume=data["volume"], viewpoints=data.get("views", data["probes"]), **fit_kwargs)
    except UsdiblError as exc:
        rec["failed"] = f"{type(exc).__name__}: {exc}"
        return rec
    rec["fit_seconds"] = time.perf_counter() - t
    tlo, thi = true_box(spec)
    err = fitted_face_errors(g.world_from_room, g.room_min, g.room_max, tlo, thi)
    flo, fhi = _world_bounds(g.world_from_room, g.room_min, g.room_max)
    p = np.asarray(cloud.points, float)
    lum = np.asarray(cloud.colors, float) @ np.array([0.2126, 0.7152, 0.0722])
    tol = float(g.stats.get("tolerance", 0.05))
    rec.update(fitted=[flo.tolist(), fhi.tolist()], true=[tlo.tolist(), thi.tolist()], face_error=err,
               worst=float(max(abs(v) for v in err.values())), stats=_small_stats(g.stats),
               points=len(p), sfm_points=int(np.sum(cloud.source == 0)))
    room = g.stats.get("room", {})
    if "planes_min" in room:   # the box before photo-consistency moved its faces
        rec["plane_error"] = fitted_face_errors(g.world_from_room, room["planes_min"], room["planes_max"], tlo, thi)
    rec["unsure_faces"] = sorted(_world_face(name, g.world_from_room) for name in
                                 {u.split(":")[0] for u in room.get("unsure", [])})
    rec["culprits"] = {name: face_culprits(p, np.asarray(cloud.source), lum, (name, axis, side), flo, fhi, tlo, thi,
                                           spec, data["lights"], tol)
                       for name, axis, side in FACES if abs(err[name]) > WRONG_FACE_M}
    return rec


def _world_face(room_side: str, world_from_room) -> str:
    """The world face name (:data:`FACES`) of a room-frame side name such as ``"xmax"``."""
    r = np.asarray(world_from_room, dtype=np.float64)
    axis, side = "xyz".index(room_side[0]), int(room_side[1:] == "max")
    w = int(np.argmax(np.abs(r[:, axis])))
    wside = side if r[w, axis] > 0 else 1 - side
    return next(n for n, a, sd in FACES if a == w and sd == wside)


def _small_stats(stats: Mapping[str, Any]) -> dict[str, Any]:
    room = stats.get("room", {})
    return {k: room[k] for k in ("unsupported", "unsure", "face_evidence", "photo", "volume_edge_points_dropped",
                                 "outside_fraction", "beyond_grid") if k in room}


def geometry_summary(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Median, 90th percentile and worst of the absolute face errors and of each room's worst."""
    ok = [r for r in records if "face_error" in r]
    faces = np.array([abs(v) for r in ok for v in r["face_error"].values()])
    worst = np.array([r["worst"] for r in ok])
    if not len(ok):
        return {"rooms": 0, "failed": len(records)}
    return {"rooms": len(ok), "failed": len(records) - len(ok),
            "face_median_m": float(np.median(faces)), "face_p90_m": float(np.percentile(faces, 90)),
            "face_worst_m": float(faces.max()), "room_worst_median_m": float(np.median(worst)),
            "room_worst_p90_m": float(np.percentile(worst, 90)),
            "rooms_within_10cm": int(np.sum(worst <= WRONG_FACE_M)),
            "wrong_faces": int(np.sum(faces > WRONG_FACE_M)),
            "wrong_faces_flagged": sum(1 for r in ok for n, v in r["face_error"].items()
                                       if abs(v) > WRONG_FACE_M and n in r.get("unsure_faces", ())),
            "wrong_faces_over_30cm": int(np.sum(faces > 0.3)),
            "wrong_faces_over_30cm_flagged": sum(1 for r in ok for n, v in r["face_error"].items()
                                                 if abs(v) > 0.3 and n in r.get("unsure_faces", ())),
            "right_faces_flagged": sum(1 for r in ok for n, v in r["face_error"].items()
                                       if abs(v) <= WRONG_FACE_M and n in r.get("unsure_faces", ()))}


def geometry_markdown(result: Mapping[str, Any]) -> str:
    """The per-room table (face offsets, m) and the distribution."""
    lines = ["| seed | size (m) | floor | ceiling | xneg | xpos | zneg | zpos | worst | unsure |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result["rooms"]:
        size = "x".join(f"{v:.1f}" for v in r["size"])
        if "face_error" not in r:
            lines.append(f"| {r['seed']} | {size} | {r.get('failed', '')} |")
            continue
        e = r["face_error"]
        unsure = ", ".join(r.get("unsure_faces", [])) or "-"
        lines.append(f"| {r['seed']} | {size} | " + " | ".join(f"{e[n]:+.2f}" for n, _, _ in FACES)
                     + f" | {r['worst']:.2f} | {unsure} |")
    s = result["summary"]
    lines += ["", f"{s.get('rooms', 0)} rooms fitted ({s.get('failed', 0)} failed); |face error| median "
              f"{s.get('face_median_m', float('nan')):.3f} m, 90th percentile {s.get('face_p90_m', float('nan')):.3f} m, "
              f"worst {s.get('face_worst_m', float('nan')):.2f} m; rooms with every face within "
              f"{WRONG_FACE_M} m: {s.get('rooms_within_10cm', 0)}"]
    return "\n".join(lines) + "\n"


def bench_geometry_family(out_dir: str | os.PathLike, quick: bool = True, *, count: int | None = None, seed: int = 0,
                          cache: str | os.PathLike | None = None) -> dict[str, Any]:
    """Fit the room box on ``count`` members from ``seed`` on (quick sizes by default) and
    compare each face with the truth; writes geometry-family.json / .md into ``out_dir``."""
    from .report import machine, write_report
    from .spatial_family import family_sizes

    sz = family_sizes(quick)
    n = int(count if count is not None else sz["count"])
    cache_dir = Path(cache) if cache is not None else Path(out_dir) / "geometry-family-cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    rooms = []
    for s in range(seed, seed + n):
        try:
            data = geometry_inputs(s, cache_dir, sz)
        except UsdiblError as exc:
            rooms.append({"seed": s, "size": [0, 0, 0], "failed": f"{type(exc).__name__}: {exc}"})
            continue
        rooms.append(fit_member(data))
        log.info("geometry family: seed %d worst face %s", s, rooms[-1].get("worst"))
    result = {"suite": "geometry-family", "machine": machine(), "sizes": {k: v for k, v in sz.items() if k != "count"},
              "seeds": [seed, seed + n - 1], "rooms": rooms, "summary": geometry_summary(rooms)}
    write_report(Path(out_dir), "geometry-family", result, geometry_markdown(result))
    return result

