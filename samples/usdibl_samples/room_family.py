"""A seeded family of rooms with known truth: the sets a lighting TD points the tool at.

``room_spec(seed)`` draws one room's description (a JSON-able dict); ``build_room(spec)`` turns
it into a :class:`usdibl_samples.family_scene.FamilyRoom` (the radiance oracle);
``make_member(out, seed)`` renders its spatial capture and writes its truth; ``room_family(out,
seed, count)`` writes ``count`` consecutive members into ``out/room_NNNN`` with an index
``out/family.json``. Seed 0 is the sample room (:func:`usdibl_samples.room.default_room` with the
sample spatial capture's 3 x 3 x 3 grid); every other seed draws:

- room floor 3 - 10 m on each side, 2.5 - 4 m high; the sample room's wall patterns scaled;
- 1 - 5 lights: rect, disk or sphere, 10 cm - 1.5 m (spheres up to 60 cm), flush with the
  ceiling, hanging up to 60 cm below it, or on a wall; coloured; light-to-wall contrast
  20x - 10^4x (log-uniform per room, each light within a factor 2 of it);
- 0 - 2 windows on distinct walls, onto a bundled panorama (courtyard, interior, studio,
  sunset), a direct sun (a 1.5 degree disc 20 - 200 times brighter than the brightest lamp,
  shining in through a window), a uniform overcast sky, or a night scene;
- 0 - 3 boxes and 0 - 2 non-box shapes (cylinders, spheres) on the floor, clear of the probes;
- a 3 x 3 x 3 probe grid, spacing 0.5 - 1.5 m (clamped to the room), centre height drawn;
  lat-long (70 %) or mirror-ball probes; with or without 12 ordinary frames; with or without
  sensor noise and tracking noise (each 50 %).

Each member's folder is a capture as :func:`usdibl_samples.captures.spatial` writes it
(``capture.json``, ``probe/``, ``truth.json``, ``truth.usda``, ``textures/``), and truth.json
also holds ``family`` (the spec), ``all_lights`` (every light with its power and energy
share), ``shapes`` and ``test_points``; truth.usda also has the DiskLights, SphereLights and
shape meshes. Mirror-ball members get ``reference/centre_latlong.exr`` (noise-free lat-long at
the probe nearest the grid centre) for the single-probe baseline.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .family_scene import DiskLight, FamilyRoom, Shape, SphereLight, light_records
from .room import (DEFAULT_PATTERNS, LIGHT_OFFSET_M, AreaLight, Box, FarField, Rect, Room, Window, box_surfaces,
                   default_room, load_far_field, bake_texture, Surface)

__all__ = ["room_spec", "build_room", "make_member", "room_family", "load_member", "test_points", "probe_positions",
           "FAMILY_VERSION", "FAR_FIELD_KINDS"]

log = logging.getLogger(__name__)

FAMILY_VERSION = 1
#: floor extent of a room on each horizontal axis (m): a small bedroom to a large stage set
ROOM_SIZE_M = (3.0, 10.0)
#: room height (m)
ROOM_HEIGHT_M = (2.5, 4.0)
#: light edge / diameter (m) and sphere diameter (m: a 1.5 m glowing sphere is no lamp)
LIGHT_SIZE_M, SPHERE_DIAMETER_M = (0.1, 1.5), (0.1, 0.6)
#: how far a hanging light hangs below the ceiling (m)
HANG_M = (0.05, 0.6)
#: light-to-wall luminance contrast (log-uniform per room)
CONTRAST = (20.0, 1.0e4)
#: the sun's radiance over the brightest lamp's, and its angular radius (degrees: 1.5, not the
#: real 0.27, so that the 1024-wide far field resolves it as a disc of about 9 texels across)
SUN_OVER_LAMP, SUN_RADIUS_DEG = (20.0, 200.0), 1.5
#: probe-grid spacing (m)
PROBE_SPACING_M = (0.5, 1.5)
#: what the windows look onto
FAR_FIELD_KINDS = ("courtyard", "interior", "studio", "sunset", "sun", "overcast", "night")
#: night: the sunset panorama dimmed by this factor (a city at night, a few lit windows)
NIGHT_SCALE = 0.003
#: clearance (m) between the probe grid (or the camera ring) and furniture, and lights and walls
_CLEAR_M = 0.3
#: light tints (RGB at luminance ~1): tungsten, warm white, neutral, cool, and two coloured gels
_TINTS = ((1.25, 0.92, 0.55), (1.12, 0.98, 0.8), (1.0, 1.0, 1.0), (0.86, 1.0, 1.2), (1.6, 0.75, 0.9),
          (0.7, 1.05, 1.3))
_WALLS = ("wall_xneg", "wall_xpos", "wall_zneg", "wall_zpos")
_INWARD = {"floor": (0, 1, 0), "ceiling": (0, -1, 0), "wall_xneg": (1, 0, 0), "wall_xpos": (-1, 0, 0),
           "wall_zneg": (0, 0, 1), "wall_zpos": (0, 0, -1)}
_Y = np.array([0.0, 1.0, 0.0])


def _lum(rgb: Sequence[float]) -> float:
    from usdibl.capture.colour import WORKING_SPACE, luminance_weights

    return float(np.asarray(rgb, dtype=np.float64) @ luminance_weights(WORKING_SPACE))


def _u(rng: np.random.Generator, lo_hi: Sequence[float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


# --------------------------------------------------------------------------------------------
# the walls of a room of any size


def _wall_rect(name: str, lo: NDArray, hi: NDArray) -> Rect:
    """The room face ``name`` facing into the room (the same rectangles as the sample room's)."""
    n = np.asarray(_INWARD[name], dtype=np.float64)
    axis = int(np.argmax(np.abs(n)))
    plane = lo[axis] if n[axis] > 0 else hi[axis]
    if axis == 1:
        eu, ev = np.array([1.0, 0, 0]), (np.array([0, 0, -1.0]) if n[1] > 0 else np.array([0, 0, 1.0]))
    else:
        ev, eu = _Y.copy(), np.cross(_Y, n)
    origin = np.where(eu + ev > 0, lo, hi)
    origin[axis] = plane
    ext = hi - lo
    return Rect(origin, eu * float(np.abs(eu) @ ext), ev * float(np.abs(ev) @ ext))


def _scaled(pattern: Mapping[str, Any], gain: float) -> dict[str, Any]:
    p = json.loads(json.dumps(pattern))
    p["rgb0"] = [gain * c for c in p["rgb0"]]
    p["rgb1"] = [gain * c for c in p["rgb1"]]
    return p


def _wall_luminance(gain: float) -> float:
    """Mean luminance of the six room faces' patterns at this gain (the contrast's reference)."""
    names = ("floor", "ceiling", *_WALLS)
    return float(np.mean([0.5 * (_lum(DEFAULT_PATTERNS[n]["rgb0"]) + _lum(DEFAULT_PATTERNS[n]["rgb1"]))
                          for n in names])) * gain


# --------------------------------------------------------------------------------------------
# drawing a room


def _draw_windows(rng: np.random.Generator, size: NDArray) -> list[dict[str, Any]]:
    """0 - 2 windows on distinct walls: wall, centre along the wall's u (m), bottom (m), w, h."""
    sx, sy, sz = size
    out = []
    for k, wall in enumerate(rng.permutation(_WALLS)[: int(rng.integers(0, 3))]):
        length = sz if wall in ("wall_xneg", "wall_xpos") else sx
        w = _u(rng, (0.8, min(2.2, length - 1.0)))
        h = _u(rng, (0.8, min(1.6, sy - 1.3)))
        along = _u(rng, (0.5 + w / 2, length - 0.5 - w / 2))
        bottom = _u(rng, (0.7, sy - 0.4 - h))
        out.append({"name": f"window_{k}", "wall": str(wall), "along": along, "bottom": bottom, "width": w,
                    "height": h})
    return out


def _window_geometry(win: Mapping[str, Any], lo: NDArray, hi: NDArray) -> tuple[Window, tuple]:
    rect = _wall_rect(win["wall"], lo, hi)
    s0 = (win["along"] - win["width"] / 2) / rect.width
    s1 = (win["along"] + win["width"] / 2) / rect.width
    t0, t1 = win["bottom"] / rect.height, (win["bottom"] + win["height"]) / rect.height
    opening = Rect(rect.point(s0, t0), rect.u * (s1 - s0), rect.v * (t1 - t0))
    return Window(win["name"], win["wall"], opening), (s0, s1, t0, t1)


def _fits(centre: NDArray, radius: float, taken: list[tuple[NDArray, float]]) -> bool:
    return all(np.linalg.norm(centre - c) >= radius + r for c, r in taken)


def _draw_light(rng: np.random.Generator, k: int, size: NDArray, lum: float,
                windows: Sequence[Mapping[str, Any]], taken: list) -> dict[str, Any] | None:
    """One light (rect, disk or sphere; flush, hanging or on a wall), or None when it finds no room."""
    sx, sy, sz = size
    lo, hi = np.array([-sx / 2, 0, -sz / 2]), np.array([sx / 2, sy, sz / 2])
    shape = str(rng.choice(["rect", "disk", "sphere"]))
    mount = str(rng.choice(["hanging", "wall"] if shape == "sphere" else ["flush", "hanging", "wall"]))
    if shape == "sphere":
        w = h = _u(rng, SPHERE_DIAMETER_M)
    else:
        w = float(np.exp(_u(rng, np.log(LIGHT_SIZE_M))))
        h = w if shape == "disk" else float(np.clip(w * np.exp(rng.uniform(-1.4, 1.4)), *LIGHT_SIZE_M))
    tint = np.asarray(_TINTS[int(rng.integers(len(_TINTS)))])
    radiance = (tint / _lum(tint) * lum * float(np.exp(rng.uniform(-np.log(2), np.log(2))))).tolist()
    rec = {"name": f"light_{k}", "shape": shape, "mount": mount, "width": w, "height": h, "radiance": radiance}
    for _ in range(50):
        if mount == "wall":
            wall = str(rng.choice(_WALLS))
            rect = _wall_rect(wall, lo, hi)
            n = np.asarray(_INWARD[wall], float)
            if rect.width < w + 2 * _CLEAR_M or sy - 0.3 - h / 2 < max(1.6, h / 2 + 0.2):
                continue
            along = _u(rng, (_CLEAR_M + w / 2, rect.width - _CLEAR_M - w / 2))
            y = _u(rng, (max(1.6, h / 2 + 0.2), sy - 0.3 - h / 2))
            off = (w / 2 + 0.1) if shape == "sphere" else LIGHT_OFFSET_M
            centre = rect.origin + rect.u / rect.width * along + _Y * y + n * off
            rec.update(wall=wall, normal=n.tolist())
            if any(wi["wall"] == wall and abs(wi["along"] - along) < (wi["width"] + w) / 2 + 0.1 for wi in windows):
                continue
        else:
            drop = LIGHT_OFFSET_M if mount == "flush" else _u(rng, HANG_M)
            half = np.hypot(w, h) / 2
            x = _u(rng, (lo[0] + _CLEAR_M + half, hi[0] - _CLEAR_M - half))
            z = _u(rng, (lo[2] + _CLEAR_M + half, hi[2] - _CLEAR_M - half))
            y = sy - drop - (w / 2 if shape == "sphere" else 0.0)
            centre = np.array([x, y, z])
            rec.update(drop=drop, normal=[0.0, -1.0, 0.0])
        bound = np.hypot(w, h) / 2 + 0.1
        if _fits(centre, bound, taken):
            taken.append((centre, bound))
            rec["centre"] = centre.tolist()
            return rec
    return None


def _draw_grid(rng: np.random.Generator, size: NDArray, lights: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The 3 x 3 x 3 probe grid: spacing, centre (clear of the walls and below the lights)."""
    sx, sy, sz = size
    spacing = min(_u(rng, PROBE_SPACING_M), (min(sx, sz) - 2 * 0.6) / 2)
    low = min([l["centre"][1] - (l["height"] / 2 if l["shape"] == "sphere" else 0.0)
               for l in lights if l["mount"] != "wall"] + [sy])
    cy = min(_u(rng, (1.2, 1.7)), low - 0.5)
    dy = max(0.15, min(spacing, cy - 0.5, low - 0.35 - cy))
    half = spacing + 0.6
    cx = _u(rng, (-sx / 2 + half, sx / 2 - half)) if sx / 2 - half > -sx / 2 + half else 0.0
    cz = _u(rng, (-sz / 2 + half, sz / 2 - half)) if sz / 2 - half > -sz / 2 + half else 0.0
    return {"grid": [3, 3, 3], "spacing": [spacing, dy, spacing], "centre": [cx, cy, cz]}


def _draw_furniture(rng: np.random.Generator, size: NDArray, keep_out: tuple[NDArray, NDArray], wall_lum: float
                    ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """0 - 3 boxes and 0 - 2 shapes on the floor, outside ``keep_out`` (lo, hi) and each other."""
    sx, sy, sz = size
    boxes, shapes, placed = [], [], [keep_out]
    def free(lo, hi):
        return all(np.any(hi <= a) or np.any(lo >= b) for a, b in placed)
    for k in range(int(rng.integers(0, 4))):
        for _ in range(30):
            ext = np.array([_u(rng, (0.4, 1.6)), _u(rng, (0.4, min(1.2, sy - 1.0))), _u(rng, (0.4, 1.6))])
            c = np.array([_u(rng, (-sx / 2 + 0.05 + ext[0] / 2, sx / 2 - 0.05 - ext[0] / 2)), 0.0,
                          _u(rng, (-sz / 2 + 0.05 + ext[2] / 2, sz / 2 - 0.05 - ext[2] / 2))])
            lo, hi = c - [ext[0] / 2, 0, ext[2] / 2], c + [ext[0] / 2, ext[1], ext[2] / 2]
            if free(lo - 0.05, hi + 0.05):
                placed.append((lo - 0.05, hi + 0.05))
                boxes.append({"name": f"box_{k}", "lo": lo.tolist(), "hi": hi.tolist(),
                              "style": str(rng.choice(["table", "cabinet"])), "gain": _u(rng, (0.5, 2.0))})
                break
    for k in range(int(rng.integers(0, 3))):
        kind = str(rng.choice(["cylinder", "sphere"]))
        for _ in range(30):
            r = _u(rng, (0.15, 0.4) if kind == "cylinder" else (0.2, 0.5))
            h = _u(rng, (0.4, 1.2)) if kind == "cylinder" else 2 * r
            x = _u(rng, (-sx / 2 + 0.05 + r, sx / 2 - 0.05 - r))
            z = _u(rng, (-sz / 2 + 0.05 + r, sz / 2 - 0.05 - r))
            lo, hi = np.array([x - r, 0, z - r]), np.array([x + r, h, z + r])
            if free(lo - 0.05, hi + 0.05):
                placed.append((lo - 0.05, hi + 0.05))
                tint = np.asarray(_TINTS[int(rng.integers(len(_TINTS)))])
                shapes.append({"name": f"shape_{k}", "kind": kind, "radius": r, "height": h,
                               "centre": [x, r if kind == "sphere" else 0.0, z],
                               "radiance": (tint / _lum(tint) * wall_lum * _u(rng, (0.5, 2.0))).tolist()})
                break
    return boxes, shapes


def _draw_far_field(rng: np.random.Generator, windows: Sequence[Mapping[str, Any]], max_lamp: float,
                    wall_lum: float) -> dict[str, Any]:
    kinds = FAR_FIELD_KINDS if windows else ("courtyard",)
    kind = str(rng.choice(kinds))
    ff: dict[str, Any] = {"kind": kind, "panorama": {"sun": "courtyard", "night": "sunset"}.get(kind, kind)}
    if kind == "overcast":
        ff.update(panorama=None, sky=wall_lum * _u(rng, (5.0, 50.0)), ground_over_sky=0.3)
    elif kind == "night":
        ff["scale"] = NIGHT_SCALE
    elif kind == "sun":
        n = np.asarray(_INWARD[windows[0]["wall"]], float)
        el, az = np.deg2rad(_u(rng, (15.0, 55.0))), np.deg2rad(_u(rng, (-30.0, 30.0)))
        horiz = -n * np.cos(az) + np.cross(_Y, -n) * np.sin(az)
        d = horiz * np.cos(el) + _Y * np.sin(el)
        ff["sun"] = {"direction": (d / np.linalg.norm(d)).tolist(), "radius_deg": SUN_RADIUS_DEG,
                     "radiance": (np.array([1.0, 0.96, 0.88]) / _lum([1.0, 0.96, 0.88]) * max_lamp
                                  * _u(rng, SUN_OVER_LAMP)).tolist(), "through": windows[0]["name"]}
    return ff


def _draw_capture(rng: np.random.Generator) -> dict[str, Any]:
    """Probe projection, ordinary frames, sensor and tracking noise."""
    noisy, tracked = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
    return {"projection": "mirrorball" if rng.random() < 0.3 else "latlong",
            "frames": bool(rng.random() < 0.5),
            "sensor": {"gain_over_wall": _u(rng, (300.0, 3000.0)), "read_noise_e": 3.0} if noisy else None,
            "tracking_noise": [_u(rng, (0.001, 0.005)), _u(rng, (0.05, 0.3))] if tracked else [0.0, 0.0]}


def _sample_room_spec() -> dict[str, Any]:
    """Seed 0: the sample room with the sample spatial capture's grid (as ``usdibl bench spatial``)."""
    return {"usdibl_room_family": FAMILY_VERSION, "seed": 0, "sample_room": True, "size": [6.0, 3.0, 5.0],
            "probe": {"grid": [3, 3, 3], "spacing": [0.75, 0.75, 0.75], "centre": [0.0, 1.5, 0.0]},
            "capture": {"projection": "latlong", "frames": True, "sensor": None, "tracking_noise": [0.0, 0.0]},
            "far_field": {"kind": "courtyard", "panorama": "courtyard"}}


def room_spec(seed: int) -> dict[str, Any]:
    """The description of family member ``seed`` (JSON-able; see the module notes for the ranges)."""
    if int(seed) == 0:
        spec = _sample_room_spec()
        spec["classes"] = _classes(spec, None)
        return spec
    rng = np.random.default_rng([int(seed), 12])
    size = np.array([_u(rng, ROOM_SIZE_M), _u(rng, ROOM_HEIGHT_M), _u(rng, ROOM_SIZE_M)])
    gain = _u(rng, (0.5, 2.0))
    wall_lum = _wall_luminance(gain)
    contrast = float(np.exp(_u(rng, np.log(CONTRAST))))
    windows = _draw_windows(rng, size)
    taken: list = []
    lights = [l for k in range(int(rng.integers(1, 6)))
              if (l := _draw_light(rng, k, size, contrast * wall_lum, windows, taken)) is not None]
    probe = _draw_grid(rng, size, lights)
    c, sp = np.asarray(probe["centre"]), np.asarray(probe["spacing"])
    ring = np.array([max(sp[0], 1.0), 0.0, max(sp[2], 1.0)]) + _CLEAR_M
    keep_out = (np.array([c[0], 0.0, c[2]]) - ring, np.array([c[0], size[1], c[2]]) + ring)
    boxes, shapes = _draw_furniture(rng, size, keep_out, wall_lum)
    max_lamp = max(_lum(l["radiance"]) for l in lights)
    spec = {"usdibl_room_family": FAMILY_VERSION, "seed": int(seed), "sample_room": False, "size": size.tolist(),
            "wall_gain": gain, "wall_luminance": wall_lum, "contrast": contrast, "windows": windows,
            "lights": lights, "boxes": boxes, "shapes": shapes, "probe": probe,
            "far_field": _draw_far_field(rng, windows, max_lamp, wall_lum), "capture": _draw_capture(rng)}
    spec["classes"] = _classes(spec, None)
    return spec


def _classes(spec: Mapping[str, Any], room: Room | None) -> list[str]:
    """Tags naming what kind of room this is (for the per-class report)."""
    if spec.get("sample_room"):
        return ["sample_room", "windows_1", "courtyard", "latlong", "frames", "rect"]
    cap, ls = spec["capture"], spec["lights"]
    tags = [f"windows_{len(spec['windows'])}", spec["far_field"]["kind"] if spec["windows"] else "no_window",
            cap["projection"], "frames" if cap["frames"] else "no_frames"]
    tags += ["noise"] if cap["sensor"] else []
    tags += ["tracking_noise"] if cap["tracking_noise"][0] > 0 else []
    tags += sorted({l["shape"] for l in ls}) + sorted({l["mount"] for l in ls})
    tags += ["large_light"] if any(max(l["width"], l["height"]) >= 1.0 for l in ls) else []
    tags += ["contrast_high"] if spec["contrast"] >= 1000 else ["contrast_low"] if spec["contrast"] < 100 else []
    tags += ["shapes"] if spec["shapes"] else []
    tags += ["small_room"] if min(spec["size"][0], spec["size"][2]) < 4.5 else []
    return tags


# --------------------------------------------------------------------------------------------
# building the room (the oracle) from its description


def _far_field_image(ff: Mapping[str, Any]) -> NDArray[np.float32]:
    """The far-field lat-long of a spec (before it is written): panorama, sky, night or sun."""
    from usdibl.probe.latlong import latlong_directions

    from .panoramas import panorama_path

    if ff["kind"] == "overcast":
        d = latlong_directions(256, 128, np.float64)
        level = np.where(d[..., 1] >= 0, ff["sky"], ff["sky"] * ff["ground_over_sky"])
        return np.repeat(level[..., None], 3, axis=2).astype(np.float32)
    img = load_far_field(panorama_path(ff["panorama"])).image.astype(np.float64) * float(ff.get("scale", 1.0))
    if "sun" in ff:
        h, w = img.shape[:2]
        d = latlong_directions(w, h, np.float64)
        inside = d @ np.asarray(ff["sun"]["direction"]) >= np.cos(np.deg2rad(ff["sun"]["radius_deg"]))
        img[inside] = ff["sun"]["radiance"]
    return img.astype(np.float32)


def _far_field(ff: Mapping[str, Any], out_dir: Path | None) -> FarField:
    """The FarField: a bundled panorama as it is, else the generated image written to
    ``out_dir/far_field_source.exr`` (the truth copies it to textures/farfield.exr)."""
    from .imageio import write_exr
    from .panoramas import panorama_path

    if ff["kind"] in ("courtyard", "interior", "studio", "sunset"):
        return load_far_field(panorama_path(ff["panorama"]))
    img = _far_field_image(ff)
    if out_dir is None:
        return FarField(image=img, source=Path(f"{ff['kind']}.exr"))
    return FarField(image=img, source=write_exr(Path(out_dir) / "far_field_source.exr", img))


def _walls(spec: Mapping[str, Any], lo: NDArray, hi: NDArray, texels_per_m: float
           ) -> tuple[list[Surface], list[Window]]:
    holes: dict[str, list] = {}
    windows = []
    for win in spec["windows"]:
        w, hole = _window_geometry(win, lo, hi)
        windows.append(w)
        holes.setdefault(win["wall"], []).append(hole)
    surfaces = []
    for name in ("floor", "ceiling", *_WALLS):
        rect = _wall_rect(name, lo, hi)
        pat = _scaled(DEFAULT_PATTERNS[name], spec["wall_gain"])
        surfaces.append(Surface(name=name, rect=rect, texture=bake_texture(pat, rect.width, rect.height, texels_per_m),
                                pattern=pat, holes=tuple(holes.get(name, ()))))
    return surfaces, windows


def _lights(spec: Mapping[str, Any]) -> tuple[list[AreaLight], list[DiskLight], list[SphereLight]]:
    rects, disks, spheres = [], [], []
    x, z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    for l in spec["lights"]:
        n = np.asarray(l["normal"], float)
        if l["shape"] == "sphere":
            spheres.append(SphereLight(l["name"], l["centre"], l["width"] / 2, l["radiance"]))
        elif l["shape"] == "disk":
            disks.append(DiskLight(l["name"], l["centre"], n, l["width"] / 2, l["radiance"]))
        elif l["mount"] == "wall":
            xa = -np.cross(_Y, n)  # (-u) x Y = n: the light's local -Z (emission) is the inward normal
            rects.append(AreaLight(l["name"], l["centre"], xa, _Y, l["width"], l["height"], l["radiance"]))
        else:
            rects.append(AreaLight(l["name"], l["centre"], x, -z, l["width"], l["height"], l["radiance"]))
    return rects, disks, spheres


def _furniture(spec: Mapping[str, Any], texels_per_m: float) -> tuple[list[Box], list[Surface], list[Shape]]:
    boxes, surfaces = [], []
    for b in spec["boxes"]:
        boxes.append(Box(b["name"], b["lo"], b["hi"]))
        pats = {"top": _scaled(DEFAULT_PATTERNS[f"{b['style']}_top"], b["gain"]),
                "side": _scaled(DEFAULT_PATTERNS[f"{b['style']}_side"], b["gain"])}
        surfaces += box_surfaces(b["name"], b["lo"], b["hi"], pats, texels_per_m)
    shapes = [Shape(s["name"], s["kind"], s["centre"], s["radius"], s["height"], s["radiance"]) for s in spec["shapes"]]
    return boxes, surfaces, shapes


def build_room(spec: Mapping[str, Any], *, texels_per_m: float = 64.0, out_dir: str | os.PathLike | None = None
               ) -> FamilyRoom:
    """The radiance oracle of a family member (``out_dir``: where a generated far field is written)."""
    if spec.get("sample_room"):
        return FamilyRoom.from_room(default_room(texels_per_m=texels_per_m))
    lo = np.array([-spec["size"][0] / 2, 0.0, -spec["size"][2] / 2])
    hi = np.array([spec["size"][0] / 2, spec["size"][1], spec["size"][2] / 2])
    surfaces, windows = _walls(spec, lo, hi, texels_per_m)
    boxes, furniture, shapes = _furniture(spec, texels_per_m)
    rects, disks, spheres = _lights(spec)
    return FamilyRoom(bounds_min=lo, bounds_max=hi, surfaces=tuple(surfaces + furniture), lights=tuple(rects),
                      windows=tuple(windows), boxes=tuple(boxes),
                      far_field=_far_field(spec["far_field"], None if out_dir is None else Path(out_dir)),
                      texels_per_m=float(texels_per_m), disk_lights=tuple(disks), sphere_lights=tuple(spheres),
                      shapes=tuple(shapes))


# --------------------------------------------------------------------------------------------
# test points


def _clamp_inside(room: Room, p: NDArray, margin: float = 0.15) -> NDArray:
    return np.clip(p, room.bounds_min + margin, room.bounds_max - margin)


def test_points(room: FamilyRoom, spec: Mapping[str, Any]) -> dict[str, tuple[list[float], str]]:
    """Where irradiance is measured: centre, near each light, corners, by each window, over furniture.

    name -> (position, what); only points inside the room and 10 cm clear of everything are kept.
    """
    c = np.asarray(spec["probe"]["centre"], float)
    cand: list[tuple[str, NDArray, str]] = [("centre", c, "the probe grid's centre (where the single probe is)")]
    for rec in light_records(room):
        n = np.asarray(rec["normal"] if rec["normal"] is not None else (0.0, -1.0, 0.0))
        p = np.asarray(rec["centre"]) + n * (0.5 + (rec["radius"] if rec["shape"] == "sphere" else 0.0))
        cand.append((f"near_{rec['name']}", _clamp_inside(room, p), f"0.5 m in front of {rec['shape']} {rec['name']}"))
    lo, hi = room.bounds_min, room.bounds_max
    corners = [(lo[0] + 0.4, 0.4, lo[2] + 0.4), (hi[0] - 0.4, 0.4, hi[2] - 0.4), (lo[0] + 0.4, 0.4, hi[2] - 0.4),
               (hi[0] - 0.4, 0.4, lo[2] + 0.4), (hi[0] - 0.4, hi[1] - 0.5, lo[2] + 0.4)]
    cand += [(f"corner_{i}", np.asarray(p), "0.4 m from two walls") for i, p in enumerate(corners)]
    for w in room.windows:
        n = room.surface(w.surface).rect.normal
        cand.append((f"by_{w.name}", w.rect.centre + 0.5 * n, f"0.5 m in front of {w.name}"))
    for b in room.boxes:
        cand.append((f"over_{b.name}", np.array([b.centre[0], b.hi[1] + 0.3, b.centre[2]]), f"0.3 m over {b.name}"))
    for s in getattr(room, "shapes", ()):
        top = s.centre[1] + (s.radius if s.kind == "sphere" else s.height)
        cand.append((f"over_{s.name}", np.array([s.centre[0], top + 0.3, s.centre[2]]), f"0.3 m over {s.kind} {s.name}"))
    out: dict[str, tuple[list[float], str]] = {}
    corners_kept = 0
    for name, p, what in cand:
        if name.startswith("corner_") and corners_kept >= 3:
            continue
        if room.contains(p, 0.1)[0]:
            out[name] = ([float(x) for x in p], what)
            corners_kept += name.startswith("corner_")
    return out


# --------------------------------------------------------------------------------------------
# writing a member: capture, truth, the extra USD prims


def probe_positions(probe: Mapping[str, Any]) -> NDArray[np.float64]:
    """(N, 3) probe positions of a spec's grid, x fastest, then y, then z (as captures.spatial)."""
    c = np.asarray(probe["centre"], float)
    axes = [np.arange(n) - (n - 1) / 2 for n in probe["grid"]]
    sp = probe["spacing"]
    return np.array([c + [x * sp[0], y * sp[1], z * sp[2]] for z in axes[2] for y in axes[1] for x in axes[0]])


def _poses(probe: Mapping[str, Any]) -> list[NDArray[np.float64]]:
    from .render import pose

    return [pose(np.eye(3), p) for p in probe_positions(probe)]


def _sensor(cap: Mapping[str, Any], wall_lum: float):
    from .render import Sensor

    s = cap["sensor"]
    return Sensor() if s is None else Sensor(gain=s["gain_over_wall"] / wall_lum, read_noise_e=s["read_noise_e"])


def _extend_usda(path: Path, room: FamilyRoom) -> None:
    """Add the DiskLights, SphereLights and shape meshes to ``truth.usda``.

    Disk and sphere lights carry their radiance in ``color`` (UsdLux gives them no texture),
    intensity 1, exposure 0, normalize false; a shape is a mesh with the room's emissive
    material reading a 4 x 4 constant texture.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    from usdibl.usd.geometry_layer import define_radiance_material

    from .imageio import write_exr

    stage = Usd.Stage.Open(str(path))
    for l in room.disk_lights + room.sphere_lights:
        cls = UsdLux.DiskLight if isinstance(l, DiskLight) else UsdLux.SphereLight
        lp = cls.Define(stage, Sdf.Path("/Room/Lights").AppendChild(l.name))
        UsdGeom.Xformable(lp).AddTransformOp().Set(Gf.Matrix4d(np.asarray(l.world_from_light).T.tolist()))
        lp.CreateRadiusAttr(float(l.radius))
        lp.CreateIntensityAttr(1.0)
        lp.CreateExposureAttr(0.0)
        lp.CreateNormalizeAttr(False)
        lp.CreateColorAttr(Gf.Vec3f(*(float(c) for c in l.radiance)))
        if isinstance(l, SphereLight):
            lp.CreateTreatAsPointAttr(False)
    for s in room.shapes:
        tex = f"textures/shape_{s.name}.exr"
        write_exr(path.parent / tex, np.broadcast_to(s.radiance, (4, 4, 3)).astype(np.float32))
        mat = define_radiance_material(stage, Sdf.Path("/Room/Materials").AppendChild(s.name), f"./{tex}")
        _shape_mesh(stage, Sdf.Path("/Room/Geometry").AppendChild(s.name), s, mat)
    stage.GetRootLayer().Save()


def _shape_mesh(stage, path, s: Shape, material, segments: int = 32) -> None:
    """A closed triangle mesh of a shape (UV sphere or capped cylinder), st constant 0.5."""
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    if s.kind == "sphere":
        th = np.linspace(0, np.pi, segments // 2 + 1)
        pts = s.centre + s.radius * np.stack([np.sin(th)[:, None] * np.cos(a), np.cos(th)[:, None] + 0 * a,
                                              np.sin(th)[:, None] * np.sin(a)], axis=-1).reshape(-1, 3)
        rows = len(th)
    else:
        ring = np.stack([s.radius * np.cos(a), 0 * a, s.radius * np.sin(a)], axis=1)
        pts = np.concatenate([s.centre + ring + [0, s.height, 0], s.centre + ring])
        rows = 2
    quads = [[i * segments + j, i * segments + (j + 1) % segments, (i + 1) * segments + (j + 1) % segments,
              (i + 1) * segments + j] for i in range(rows - 1) for j in range(segments)]
    counts, idx = [4] * len(quads), [k for q in quads for k in q]
    if s.kind == "cylinder":
        counts.append(segments)
        idx += list(range(segments - 1, -1, -1))
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(idx))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray.FromNumpy(np.full((len(pts), 2), 0.5, np.float32)))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


def _extend_truth(out: Path, room: FamilyRoom, spec: Mapping[str, Any], reference: str | None) -> None:
    from .truth import write_json

    data = json.loads((out / "truth.json").read_text())
    data["family"] = dict(spec)
    data["all_lights"] = light_records(room)
    data["disk_lights"] = [r for r in data["all_lights"] if r["shape"] == "disk"]
    data["sphere_lights"] = [r for r in data["all_lights"] if r["shape"] == "sphere"]
    data["shapes"] = [{"name": s.name, "kind": s.kind, "centre": s.centre.tolist(), "radius": s.radius,
                       "height": s.height, "radiance": [float(c) for c in s.radiance],
                       "texture": f"textures/shape_{s.name}.exr"} for s in room.shapes]
    data["test_points"] = {k: {"position": p, "what": w} for k, (p, w) in test_points(room, spec).items()}
    data["reference_latlong"] = reference
    write_json(out / "truth.json", data)


def make_member(out_dir: str | os.PathLike, seed: int, *, res: int | None = None, supersample: int | None = None,
                views: int = 12, camera_size: tuple[int, int, float] = (320, 240, 250.0),
                texels_per_m: float = 64.0, progress: bool = False) -> Path:
    """Render family member ``seed`` into ``out_dir`` (a spatial capture with its truth); its manifest.

    ``res`` / ``supersample`` default to the sample captures' (lat-long 512, 2 x 2; mirror ball
    256, 4 x 4); members with ordinary frames get ``views`` pinhole views of ``camera_size``
    (width, height, fx) on a 1 m ring around the grid centre.
    """
    from . import captures
    from .imageio import write_exr
    from .render import render_latlong

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = room_spec(seed)
    room = build_room(spec, texels_per_m=texels_per_m, out_dir=out)
    cap = spec["capture"]
    poses = _poses(spec["probe"])
    records, images = [], []
    if cap["frames"] and views:
        cw, ch, cf = camera_size
        records, images = captures._camera_records(room, captures.camera_poses(views, spec["probe"]["centre"]), int(cw),
                                                   int(ch), float(cf), None, None, None, 3, progress,
                                                   f"room {seed} cameras")
    wall_lum = spec.get("wall_luminance", _wall_luminance(1.0))
    manifest = captures._probe_capture(
        out, name=f"room_family_{seed:04d}", kind="room-family", rooms=[room] * len(poses), poses=poses,
        first_frame=1001, projection=cap["projection"], res=res, supersample=supersample, distance_over_radius=None,
        reflectance=0.6, radius_m=0.05, fps=25.0, sensor=_sensor(cap, wall_lum),
        tracking_noise=cap["tracking_noise"], seed=int(seed), write_clean=False, progress=progress,
        parameters={"seed": int(seed), "family": FAMILY_VERSION, "grid": spec["probe"]["grid"],
                    "texels_per_m": texels_per_m, "cameras": len(records)},
        camera_records=records, camera_images=images)
    reference = None
    if cap["projection"] == "mirrorball":
        c = np.asarray(spec["probe"]["centre"])
        near = min(poses, key=lambda m: float(np.linalg.norm(m[:3, 3] - c)))
        reference = "reference/centre_latlong.exr"
        write_exr(out / reference, render_latlong(room, near, 2 * (res or 256), supersample=2))
    _extend_truth(out, room, spec, reference)
    _extend_usda(out / "truth.usda", room)
    return manifest


def load_member(folder: str | os.PathLike, *, texels_per_m: float | None = None) -> tuple[FamilyRoom, dict[str, Any]]:
    """The oracle and truth.json of a member written by :func:`make_member` (rebuilt from its spec)."""
    folder = Path(folder)
    truth = json.loads((folder / "truth.json").read_text())
    tpm = float(texels_per_m if texels_per_m is not None else truth["texels_per_m"])
    room = build_room(truth["family"], texels_per_m=tpm)
    if truth["family"]["far_field"]["kind"] not in ("courtyard", "interior", "studio", "sunset"):
        room = _with_far_field(room, folder)
    return room, truth


def _with_far_field(room: FamilyRoom, folder: Path) -> FamilyRoom:
    import dataclasses

    return dataclasses.replace(room, far_field=load_far_field(folder / "textures" / "farfield.exr"))


def room_family(out_dir: str | os.PathLike, *, seed: int = 0, count: int = 1, progress: bool = False,
                **member_kw: Any) -> list[Path]:
    """Members ``seed`` .. ``seed + count - 1`` in ``out_dir/room_NNNN``; index ``out_dir/family.json``.

    ``member_kw`` goes to :func:`make_member` (res, supersample, views, camera_size, texels_per_m).
    """
    from .truth import write_json

    out = Path(out_dir)
    paths, index = [], []
    for s in range(int(seed), int(seed) + int(count)):
        folder = out / f"room_{s:04d}"
        paths.append(make_member(folder, s, progress=progress, **member_kw))
        spec = room_spec(s)
        index.append({"seed": s, "folder": folder.name, "classes": spec["classes"]})
        log.info("room family: member %d written to %s", s, folder)
    write_json(out / "family.json", {"usdibl_room_family": FAMILY_VERSION, "members": index,
                                     "sizes": {k: v for k, v in member_kw.items() if k != "camera_size"}})
    return paths
