"""Lights and fitted meshes made consistent: lights seated on their surfaces, meshes that hide a
light from the capture positions dropped."""
from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geom.furniture import PIECE_OF_STAT
from ..geometry import SurfaceMesh
from ..light import AreaLight
from ..light_extraction.room import FACE_SNAP_DEG
from .atlas import MeshAtlas
from .caster import HIT_MESH, Caster

__all__ = ["seat_lights", "clear_lines_of_sight", "KEEP_SOLID_ANGLE", "VIEW_DEPTH_KEY"]

log = logging.getLogger("usdibl.spatial.reproject")

#: A disk or sphere is probed on a grid over 0.7 of its diameter (the grid's corners stay
#: inside the round outline: 0.7 < 1 / sqrt(2)).
ROUND_PROBE_SHARE = 0.7

#: Lines of sight stop 1 cm short of the light (they must not hit the surface it sits on).
SIGHT_STOP_SHORT_M = 0.01

#: A fitted mesh blocking more than a tenth of a light's lines of sight is wrong.
MAX_BLOCKED_SHARE = 0.1

#: A fitted box or hull whose bounds, grown by this margin (m), reach one of the points on a
#: light that the lines of sight aim at (the ``grid`` x ``grid`` over it) touches the light: it is a cluster of depth points of the light itself or
#: of its halo, not furniture (the geometry fit's 5 cm tolerance; in the room family, seed 14's
#: box_00 straddled its hanging disk's plane, 1 cm below and 6 cm above it, and hid the disk's
#: middle from a point 0.5 m below: irradiance 11 % off there, 0.08 sr of 6.5 lux-like missing).
LIGHT_CONTACT_M = 0.05

#: A line of sight from a capture position to a point on a light counts only when that
#: position's probe image saw the light along it: its brightest sample among the
#: :data:`SIGHT_NEIGHBOURS` nearest in direction is at least this share of the light's radiance.
#: The family's lamps are 20 - 10^4 times brighter than the walls (usdibl_samples.room_family),
#: so a sample under a twentieth of the lamp sees a surface in front of it: that position did
#: not see the lamp, and a fitted mesh on the line is no evidence against the mesh (family seed 9
#: at full size: the cabinet grown to its true depth, x -2.26 .. -1.15 m, hid the lamp from the
#: low probes the true cabinet hides it from, 83 of 675 lines, and was dropped).
SIGHT_SEEN_SHARE = 0.05
#: ...(the nearest samples' maximum: a small lamp is a pixel or two wide at 64 px; 9 samples are
#: a probe pixel's 3 x 3 neighbourhood).
SIGHT_NEIGHBOURS = 9

#: How far beyond ``tolerance`` the seating ray may find the surface (twice: the light may be
#: up to ``tolerance`` behind it, and the ray starts ``tolerance`` in front).
SEAT_REACH = 2.0

#: A seated light tilted by more than the face snap's angle but by at most this many degrees
#: is still turned parallel to its surface when, left tilted, its rim would dip more than the
#: tolerance behind that surface: a panel whose centre lies on a ceiling cannot pass through it,
#: so the tilt is the fit's error, not the lamp's. (The lit room of usdibl_samples.lit_room at
#: the test's 64 px: its 0.4 m panel, found by the ray-convergence seeds, came out 19.4 degrees
#: off the ceiling, its centre 2 mm below it: half of it above the ceiling, the floor's
#: median reflectance +5.7 %; flat, -2.4 to -3.4 % (the panel 17 % too large). Before the ray
#: seeds it was not found at all and its ceiling texels emitted in its place: +0.9 %.) Beyond 45 degrees a
#: panel faces along its surface more than away from it: it is not on that surface.
CUT_MAX_TILT_DEG = 45.0


def _flatten(light: AreaLight, tilt_deg: float, max_tilt_deg: float, tolerance: float) -> bool:
    """Turn the light parallel to its surface: within the face snap's tilt, or tilted so far
    (up to :data:`CUT_MAX_TILT_DEG`) that its rim (a rect's half diagonal, a disk's radius) would
    pass through the surface by more than ``tolerance``."""
    if tilt_deg <= max_tilt_deg:
        return True
    rim = 0.5 * math.hypot(light.width, light.height) if light.shape == "rect" else float(light.radius)
    return tilt_deg <= CUT_MAX_TILT_DEG and rim * math.sin(math.radians(tilt_deg)) > tolerance


#: Whether seating keeps the solid angle the views measured when it moves a light along its
#: emission: its extent scaled by the views' distance (:func:`_depth_scale`, from
#: ``stats[VIEW_DEPTH_KEY]``, which the stage copies from the extraction's ``view_depth_m``). On
#: since the ninth session (H1): the lit room at 64 px, its 0.6 m panel fitted 3.1 cm behind its
#: ceiling, 1.068 -> 0.992 of its area (floor albedo -5.6 -> -1.9 %); the take at 128 px and the
#: family's lights are seated after the room step put them on their face (shifts < 1 mm: no change).
KEEP_SOLID_ANGLE = True
#: The stats key seating reads the views' depth from (not ``view_depth_m``: the room step reads
#: that one, and scales a light it puts on a face only where the stage carries it,
#: ``spatial_stage.ROOM_STEP_KEEPS_SOLID_ANGLE``).
VIEW_DEPTH_KEY = "seating_view_depth_m"


def _depth_scale(light: AreaLight, shift: float) -> float:
    """The factor on a planar light's extent when it is moved ``shift`` metres along its emission
    (towards the views: > 0): the light is the cross-section of the probes' cone of rays, so its
    extent scales with their distance (``stats[VIEW_DEPTH_KEY]``, the views' median depth from the
    fitted plane; 1 without it, or when the move would reach the views). The lit room of
    usdibl_samples.lit_room at 64 px: its 0.6 m panel fitted 3.1 cm behind its ceiling (views 0.8
    - 1.8 m below), its pixels' coverage area 1.068 of the truth on the fitted plane and 0.989 on
    the true one; seated without the factor it kept the 1.068."""
    depth = float((light.stats or {}).get(VIEW_DEPTH_KEY) or 0.0)
    if not KEEP_SOLID_ANGLE or light.shape not in ("rect", "disk") or depth <= 0 or depth - shift <= 0:
        return 1.0
    return (depth - shift) / depth


def seat_lights(lights: Sequence[AreaLight], atlases: Sequence[MeshAtlas], *, tolerance: float,
                offset: float = 0.002, max_tilt_deg: float = FACE_SNAP_DEG) -> tuple[list[AreaLight], list[dict[str, Any]]]:
    """Put each light just in front of the surface it hangs on.

    A light found in the focal volume and a surface fitted to points can disagree by a few
    millimetres; a light behind its ceiling would be hidden from every sample and every
    renderer, and a light tilted by a degree against its ceiling dips behind it at one edge. A
    light whose centre lies within ``tolerance`` of a surface along its emission direction (in
    front of or behind it) is turned parallel to that surface when within ``max_tilt_deg`` of
    it (or when, left tilted, it would pass through the surface: :data:`CUT_MAX_TILT_DEG`), and
    moved to ``offset`` in front of it. The tilt limit is the extraction's face snap
    (:data:`~usdibl.spatial.light_extraction.room.FACE_SNAP_DEG`, 15 degrees): one rule for when a
    panel is taken to lie on a surface. (At 10 degrees the take room's strip and accent, fitted
    11-12 degrees off their ceiling on the true geometry, stayed tilted and delivered 0.73 of the
    direct light on the +Z wall, so its reflectance read +34 %; docs/reflectance.md.)

    Returns
    -------
    lights, moves (name and signed distance moved along the emission direction)
    """
    if not lights or not atlases:
        return list(lights), []
    caster = Caster(atlases, ())
    out, moves = [], []
    for light in lights:
        if light.shape == "sphere":
            out.append(light)
            continue
        m = np.asarray(light.world_from_light, dtype=np.float64).copy()
        e = light.emission_direction
        c = m[:3, 3]
        start = c + e * float(tolerance)
        h = caster.cast(start[None], (-e)[None])
        if h.kind[0] != HIT_MESH or not np.isfinite(h.distance[0]) or h.distance[0] > SEAT_REACH * tolerance:
            out.append(light)
            continue
        a = atlases[int(h.target[0])]
        tri = a.points[a.faces[int(h.tri[0])]]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        n /= np.linalg.norm(n)
        if n @ e < 0:
            n = -n  # the surface's side the light shines into
        tilt = math.degrees(math.acos(float(np.clip(n @ e, -1.0, 1.0))))
        flat = _flatten(light, tilt, max_tilt_deg, float(tolerance))
        if flat:
            # parallel to its surface: emission along the surface normal, axes re-orthonormalised
            z = -n
            x = m[:3, 0] - (m[:3, 0] @ z) * z
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            sx, sy = np.linalg.norm(m[:3, 0]), np.linalg.norm(m[:3, 1])
            m[:3, 0], m[:3, 1], m[:3, 2] = x * sx, y * sy, z * np.linalg.norm(m[:3, 2])
            e = n
        surface = start - light.emission_direction * float(h.distance[0])
        target = c + e * (float((surface - c) @ e) + float(offset))
        shift = float((target - c) @ e)
        if abs(shift) < 1e-9 and tilt < 1e-9:
            out.append(light)
            continue
        m[:3, 3] = target
        k = _depth_scale(light, shift)
        out.append(replace(light, world_from_light=m, width=float(light.width) * k, height=float(light.height) * k,
                           radius=float(light.radius) * k,
                           stats={**dict(light.stats), "seated_shift_m": shift, "seated_tilt_deg": tilt if flat else 0.0,
                                  "seated_extent_scale": k}))
        moves.append({"light": light.name, "shift_m": shift, "tilt_removed_deg": tilt if flat else 0.0,
                      "extent_scale": k})
        log.info("light %s moved %.4f m along its emission (tilt %.2f deg removed) to sit %.3f m in front of "
                 "its surface", light.name, shift, tilt if flat else 0.0, offset)
    return out, moves


def _light_targets(light: AreaLight, grid: int) -> NDArray:
    """The ``grid`` x ``grid`` points on a light (world) that the lines of sight aim at."""
    f = (np.arange(grid) + 0.5) / grid - 0.5
    m = np.asarray(light.world_from_light, dtype=np.float64)
    if light.shape == "rect":
        gx, gy = np.meshgrid(f * light.width, f * light.height)
    else:
        gx, gy = np.meshgrid(f * 2 * light.radius * ROUND_PROBE_SHARE, f * 2 * light.radius * ROUND_PROBE_SHARE)
    local = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    return local @ m[:3, :3].T + m[:3, 3]


def _seen_lines(sight: Any, light: AreaLight, position_index: NDArray, dirs: NDArray,
                trees: dict[int, Any]) -> NDArray:
    """Which lines of sight (unit ``dirs`` from the capture positions ``position_index``) the
    probe images saw ``light`` along (:data:`SIGHT_SEEN_SHARE`); all without ``sight``
    (``(directions, luminance, position index, RGB luminance weights)`` of the samples) or
    without the light's radiance. ``trees`` caches each position's samples (kd-tree, luminance)."""
    if sight is None or light.radiance is None:
        return np.ones(len(dirs), bool)
    from scipy.spatial import cKDTree

    sdirs, slum, sframe, weights = sight
    level = SIGHT_SEEN_SHARE * float(np.asarray(light.radiance, np.float64) @ np.asarray(weights, np.float64))
    seen = np.ones(len(dirs), bool)
    for i in np.unique(position_index):
        if int(i) not in trees:
            own = np.flatnonzero(sframe == i)
            trees[int(i)] = (cKDTree(sdirs[own]), slum[own]) if len(own) >= SIGHT_NEIGHBOURS else None
        if trees[int(i)] is None:
            continue
        tree, lum = trees[int(i)]
        sel = position_index == i
        _, nn = tree.query(dirs[sel], k=SIGHT_NEIGHBOURS)
        seen[sel] = lum[nn].max(axis=1) >= level
    return seen


def clear_lines_of_sight(meshes: Sequence[SurfaceMesh], lights: Sequence[AreaLight], positions: ArrayLike, *,
                         kinds: Sequence[str] = ("box", "remainder"), grid: int = 5, sight: Any = None
                         ) -> tuple[list[SurfaceMesh], list[dict[str, Any]]]:
    """Drop fitted meshes that hide a light from the capture positions, or enclose one.

    The lights were found from the samples, so every capture position that saw a light had a
    clear line of sight to it: a fitted box or hull between them (a cluster of depth-from-focus
    outliers near the light) is wrong. Meshes of ``kinds`` that block more than a tenth of the
    lines from the positions to a ``grid`` x ``grid`` of points on each light, that contain a
    capture position, or whose bounds come within :data:`LIGHT_CONTACT_M` of one of those points
    on a light (a cluster of the light's own depth points or its halo: furniture does not touch
    the lamps) are dropped with a warning; room faces and user meshes are not judged. With
    ``sight`` (the radiance samples' ``(directions, luminance, capture position index, RGB
    luminance weights)``), only the lines along which a position's probe image saw the light are
    counted (:data:`SIGHT_SEEN_SHARE`): a position the true furniture hides a lamp from says
    nothing against a box fitted there.

    Returns
    -------
    kept meshes, list of {mesh, reason}
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    dropped: list[dict[str, Any]] = []
    if not len(meshes):
        return list(meshes), dropped
    tris, owner = [], []
    for i, m in enumerate(meshes):
        if m.kind not in kinds:
            continue
        t = m.points[m.faces]
        tris.append(t)
        owner.append(np.full(len(t), i))
    if not tris:
        return list(meshes), dropped
    from embreex import rtcore as rtc
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    tri = np.concatenate(tris).astype(np.float32)
    own = np.concatenate(owner)
    dev = rtc.EmbreeDevice()
    scene = rtcs.EmbreeScene(dev)
    TriangleMesh(scene, tri)
    blocked = np.zeros(len(meshes))
    total = 0
    outline, trees = [], {}
    for light in lights:
        targets = _light_targets(light, grid)
        outline.append(targets)
        o = np.repeat(pos, len(targets), axis=0)
        tg = np.tile(targets, (len(pos), 1))
        d = tg - o
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        seen = _seen_lines(sight, light, np.repeat(np.arange(len(pos)), len(targets)), d, trees)
        o, d, dist = o[seen], d[seen], dist[seen]
        res = scene.run(o.astype(np.float32), d.astype(np.float32), dists=(dist - SIGHT_STOP_SHORT_M).astype(np.float32), output=1)
        prim = np.asarray(res["primID"]).astype(np.int64)
        hit = prim >= 0
        np.add.at(blocked, own[prim[hit]], 1.0)
        total += len(o)
    reasons: dict[int, str] = {}
    for i, mesh in enumerate(meshes):
        if mesh.kind not in kinds:
            continue
        if total and blocked[i] > MAX_BLOCKED_SHARE * total / max(len(lights), 1):
            reasons[i] = f"hides a light from the capture positions ({int(blocked[i])} of {total} lines of sight)"
        elif (why := _bounds_reason(mesh, pos, np.concatenate(outline) if outline else np.zeros((0, 3)))):
            reasons[i] = why
    _siblings_condemned(meshes, reasons, kinds)
    kept = []
    for i, mesh in enumerate(meshes):
        if i in reasons:
            dropped.append({"mesh": mesh.name, "reason": reasons[i]})
            log.warning("fitted mesh %s dropped: it %s", mesh.name, reasons[i])
            continue
        kept.append(mesh)
    return kept, dropped


def _siblings_condemned(meshes: Sequence[SurfaceMesh], reasons: dict[int, str], kinds: Sequence[str]) -> None:
    """Add to ``reasons`` the pieces cut from the same stereo cluster as a condemned mesh
    (:data:`~usdibl.spatial.geom.furniture.PIECE_OF_STAT`): the pieces are one cluster's
    evidence, cut only to mesh it, and the whole cluster would have been dropped. (At 64 px,
    `make test`'s family seed 13's cluster of chance agreements, 3.5 x 1.8 x 4.1 m, was cut in
    two: the low piece hid the lamp and was dropped, the high piece by the -Z wall stayed as a
    floating box 0.95 - 1.92 m high where nothing stands, and the single-probe ratio target was
    lost: near_light_2 9.0 -> 11.7 %.)"""
    bad = {meshes[i].stats.get(PIECE_OF_STAT) for i in reasons} - {None}
    for i, mesh in enumerate(meshes):
        group = mesh.stats.get(PIECE_OF_STAT)
        if i not in reasons and mesh.kind in kinds and group is not None and group in bad:
            first = next(meshes[j].name for j in sorted(reasons) if meshes[j].stats.get(PIECE_OF_STAT) == group)
            reasons[i] = f"is a piece of the stereo cluster of {first}, which was dropped"


def _bounds_reason(mesh: SurfaceMesh, positions: np.ndarray, light_points: np.ndarray) -> str | None:
    """Why a fitted mesh's bounds condemn it (a capture position inside them, or a point on a
    light within :data:`LIGHT_CONTACT_M` of them), or None."""
    lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
    if np.any(np.all((positions > lo) & (positions < hi), axis=1)):
        return "contains a capture position"
    near = (light_points >= lo - LIGHT_CONTACT_M) & (light_points <= hi + LIGHT_CONTACT_M)
    if np.any(np.all(near, axis=1)):
        return f"touches a light (its bounds within {LIGHT_CONTACT_M:g} m of a point on a light)"
    return None
