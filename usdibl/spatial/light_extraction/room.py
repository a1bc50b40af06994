"""Lights against the reconstructed room: none outside it.

A light whose centre lies outside the room's box (``LightSettings.room_bounds``) by more than
:data:`ROOM_TOLERANCE_M` cannot be a lamp of the room: it is what rays converging nowhere
inside (a distant source, rays through an opening) were fitted as. It is dropped and counted.
A light kept (within the tolerance) but behind a face of the box, or nearer to it than
:data:`SNAP_INSET_M`, is moved just inside, so that no fitted surface hides it. The spatial
stage applies :func:`lights_inside_room` once the room is reconstructed.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from ..light import AreaLight
from .vectors import canonical_axes, normalised

__all__ = ["ROOM_TOLERANCE_M", "SNAP_INSET_M", "BALL_FACE_RATIO", "FACE_SNAP_M", "FACE_SNAP_DEG", "UNRESOLVED_SNAP_DEG",
           "outside_room",
           "lights_inside_room"]

#: How far outside the room box a light's centre may lie, metres (0.1: the box is estimated
#: from surfaces to a few centimetres, and a flush light's centre lies on the ceiling).
ROOM_TOLERANCE_M = 0.1
#: A kept light that lies outside the box (within the tolerance) or closer than this to a face
#: is moved inside, to this distance from the face (sphere lights: their radius more), metres.
#: Left behind the fitted ceiling, a flush panel emits into the ceiling mesh's back and lights
#: nothing in a renderer (the take of usdibl_samples.lit_room_video: a key light 5 cm above its
#: fitted ceiling); 2 mm is where the family's flush lights hang below their ceiling.
SNAP_INSET_M = 0.002
#: A sphere light whose centre lies nearer to a face of the room box than this fraction of its
#: radius (or behind it) would cut that face: it is no ball but a disk on the face, seen head-on
#: (a disk facing the capture positions and a ball cast the same bright rays, and the views meet
#: at the disk's centre, on the face). It becomes a disk of the same radius on that face, facing
#: into the room (flag ``ball_on_face``). The family (seeds 0 - 23, quick sizes, the true box):
#: the one disk fitted as a ball (seed 17's 1.3 m^2 wall disk, 3.6 m away) 0.02 of its radius
#: from its wall, every extracted ball 1.39 radii or more from the nearest face (the generator
#: hangs balls clear of every face: at least their radius + 5 cm); 0.5 lies between.
BALL_FACE_RATIO = 0.5
#: A rect or disk whose centre lies within FACE_SNAP_M in front of a face of the room box (or
#: behind it, within :data:`ROOM_TOLERANCE_M`) and whose plane is within FACE_SNAP_DEG of the face's is mounted on that face: its
#: centre is put on the face, its emission along the face's inward normal and, within the same
#: angle, a rect's edges along the room's axes (flag ``on_face``). The rays fix a flush panel's
#: plane to a few degrees only (the take room of usdibl_samples.lit_room_video at its test
#: size, 128 x 64 lat-longs: ceiling panels tilted 4 - 12 degrees, which moved the irradiance
#: 0.8 m below a neighbouring lamp by 28 %). 0.03 m: the family's flush and wall lights lie 2 mm
#: from their face, its hanging ones 5 cm or more below the ceiling (``HANG_M``), so none of
#: these is moved onto the ceiling. 15 degrees: the family's planar lights all face along a
#: room axis; a panel within 3 cm of a face and tilted by more would cut into it once it is
#: 25 cm across (0.5 x 0.25 m x sin 15 degrees).
FACE_SNAP_M = 0.03
FACE_SNAP_DEG = 15.0
#: The angle of the face snap for a light flagged ``unresolved`` (a pixel or two of its nearest
#: view: its rays fix its centre and power, not its facing). The family's unresolved wall lamps
#: within 3 cm of their wall came out 32 - 35 degrees off it (seeds 15 and 23 at quick sizes, the
#: latter 100 % of the room's light: left tilted, the room's worst point 42 %, on the wall 33 %
#: or less); 60 degrees takes them and leaves a light seen nearly edge-on alone.
UNRESOLVED_SNAP_DEG = 60.0


def outside_room(light: AreaLight, bounds: Sequence[Sequence[float]] | None) -> float:
    """How far (metres) the light's centre lies outside the room box (0 inside, or no box)."""
    if bounds is None:
        return 0.0
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    c = light.centre
    out = np.maximum(np.maximum(lo - c, c - hi), 0.0)
    return float(np.linalg.norm(out))


def lights_inside_room(lights: Sequence[AreaLight], world_from_room: Any, room_min: Any, room_max: Any
                       ) -> tuple[list[AreaLight], list[str]]:
    """The lights whose centres lie in the room box (room frame: ``world_from_room`` 3x3 maps its
    axes to world; ``room_min`` / ``room_max`` its corners, None: no room, every light kept), and
    one line for each light dropped."""
    if room_min is None or room_max is None:
        return list(lights), []
    r = np.asarray(world_from_room, dtype=np.float64).reshape(3, 3)
    lo, hi = np.asarray(room_min, dtype=np.float64), np.asarray(room_max, dtype=np.float64)
    kept, dropped = [], []
    for x in lights:
        c = r.T @ x.centre                                  # the centre in the room frame
        out = float(np.linalg.norm(np.maximum(np.maximum(lo - c, c - hi), 0.0)))
        if out > ROOM_TOLERANCE_M and not _ball_across_face(x, lo, hi, c):
            dropped.append(f"{x.name or x.shape} ({x.describe()}) dropped: {out:.2f} m outside the reconstructed room")
            continue
        for step in (_ball_on_face, _on_face):
            x, line = step(x, r, lo, hi, c)
            if line:
                dropped.append(line)
                c = r.T @ x.centre
        moved, line = _snap_inside(x, r, lo, hi, c)
        if line:
            dropped.append(line)
        kept.append(moved)
    return kept, dropped


def _ball_across_face(x: AreaLight, lo: np.ndarray, hi: np.ndarray, c: np.ndarray) -> bool:
    """Whether a sphere ``x`` whose centre ``c`` (room frame) lies beyond the box lies beyond one
    face only, by less than :data:`BALL_FACE_RATIO` of its radius: its front half is in the room,
    so it is the disk on that face that :func:`_ball_on_face` makes of it, not a light outside the
    room. Family seed 17 (quick sizes, the whole stage): its 1.26 m^2 wall disk, 3.6 m from the
    probes and seen head-on, fitted as a ball of radius 0.62 m centred 9 cm beyond the true wall,
    whose fitted position lies 4 cm inside the true one: 13 cm beyond the fitted face (0.21 of the
    radius), so it was dropped as outside the room (tolerance 0.1 m), where against the true box it
    became the disk (found, 0.6 cm off). The family's other balls lie 1.39 radii or more in front
    of every face."""
    if x.shape != "sphere" or x.radius <= 0:
        return False
    beyond = np.maximum(np.maximum(lo - c, c - hi), 0.0)
    return int(np.count_nonzero(beyond > 0)) == 1 and float(beyond.max()) < BALL_FACE_RATIO * float(x.radius)


def _snap_inside(x: AreaLight, r: np.ndarray, lo: np.ndarray, hi: np.ndarray, c: np.ndarray
                 ) -> tuple[AreaLight, str]:
    """``x`` moved inside the box to :data:`SNAP_INSET_M` from the faces it lies beyond (or
    nearer than that), with one line saying so; ``x`` itself and "" when it is well inside."""
    inset = SNAP_INSET_M + (float(x.radius) if x.shape == "sphere" else 0.0)
    a, b = lo + inset, hi - inset
    target = np.where(a <= b, np.clip(c, a, b), (lo + hi) / 2)
    shift = target - c
    if not np.any(np.abs(shift) > 1e-12):
        return x, ""
    m = np.array(x.world_from_light, dtype=np.float64)
    m[:3, 3] += r @ shift
    moved = dataclasses.replace(x, world_from_light=m, flags=tuple(dict.fromkeys((*x.flags, "moved_inside_room"))))
    return moved, (f"{x.name or x.shape} ({x.describe()}) moved {np.linalg.norm(shift) * 100:.1f} cm inside the "
                   "reconstructed room (it lay behind a fitted surface)")


def _face_point(c: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Face ``k`` of the box (0-2: the min faces x, y, z; 3-5: the max faces): its axis, its inward
    normal (room frame) and the point ``c`` moved onto it, :data:`SNAP_INSET_M` inside."""
    axis = k % 3
    inward = np.zeros(3)
    inward[axis] = 1.0 if k < 3 else -1.0
    on_face = np.array(c, dtype=np.float64)
    on_face[axis] = lo[axis] + SNAP_INSET_M if k < 3 else hi[axis] - SNAP_INSET_M   # just inside it
    return axis, inward, on_face


def _ball_on_face(x: AreaLight, r: np.ndarray, lo: np.ndarray, hi: np.ndarray, c: np.ndarray
                  ) -> tuple[AreaLight, str]:
    """A sphere ``x`` whose centre ``c`` (room frame) lies within :data:`BALL_FACE_RATIO` of its
    radius of a face of the box (or beyond it) as a disk of its radius on that face, facing into
    the room, and one line saying so; ``x`` and "" otherwise."""
    if x.shape != "sphere" or x.radius <= 0:
        return x, ""
    dist = np.concatenate([c - lo, hi - c])           # to the faces x-, y-, z-, x+, y+, z+
    k = int(np.argmin(dist))
    if dist[k] >= BALL_FACE_RATIO * float(x.radius):
        return x, ""
    axis, inward, on_face = _face_point(c, lo, hi, k)
    on_face = _rays_plane(x, r, on_face, axis, inward)
    n = r @ inward                                    # world emission direction
    ex, ey, _, _ = canonical_axes(r[:, (axis + 1) % 3], r[:, (axis + 2) % 3], n, 1.0, 1.0)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ex, ey, -n, r @ on_face
    custom = dict(x.custom)
    unsure = [u for u in custom.get("unsure", []) if u != "sphere_or_disk"]
    if unsure:
        custom["unsure"] = unsure
        custom["unsure_reason"] = "; ".join(w for w in str(custom.get("unsure_reason", "")).split("; ")
                                            if w and not w.startswith("disk and sphere"))
    else:
        custom.pop("unsure", None)
        custom.pop("unsure_reason", None)
    custom["shape_from_room"] = (f"fitted as a ball of radius {x.radius * 100:.0f} cm centred {dist[k] * 100:.0f} cm "
                                 "in front of a room face (negative: behind it): a disk on the face")
    disk = dataclasses.replace(x, shape="disk", world_from_light=m, width=2 * float(x.radius),
                               height=2 * float(x.radius), custom=custom,
                               flags=tuple(dict.fromkeys((*x.flags, "ball_on_face"))))
    where = f"{dist[k] * 100:.1f} cm in front of" if dist[k] >= 0 else f"{-dist[k] * 100:.1f} cm behind"
    return disk, (f"{x.name or x.shape} ({x.describe()}) is a disk on a room face: a ball of its radius centred "
                  f"{where} the face would cut it")


def _rays_plane(x: AreaLight, r: np.ndarray, on_face: np.ndarray, axis: int, inward: np.ndarray) -> np.ndarray:
    """Where along the face's normal the disk made of the ball ``x`` lies: on the plane where its
    bright rays agree (``stats["disk_alternative"]``, the disk fit of its window) when that plane
    is within :data:`FACE_SNAP_DEG` of the face and lies in front of it by more than
    :data:`FACE_SNAP_M` (nearer, a planar light is put on the face too) and at most
    :data:`ROOM_TOLERANCE_M`; on the face (``on_face``, room frame) otherwise (behind it, or no
    alternative). The fitted face is an estimate too: family seed 17 at 512 px, the whole stage,
    its +X wall fitted 6.7 cm outside the true one, put the head-on wall disk 6.7 cm off; its rays
    agree 0.7 cm from the true wall there (1.4 cm in front of it at 128 px)."""
    alt = (x.stats or {}).get("disk_alternative")
    if not alt:
        return on_face
    n_alt = r.T @ np.asarray(alt["normal"], dtype=np.float64)
    c_alt = r.T @ np.asarray(alt["centre"], dtype=np.float64)
    if abs(float(n_alt @ inward)) < np.cos(np.radians(FACE_SNAP_DEG)):
        return on_face
    ahead = float((c_alt[axis] - on_face[axis]) * inward[axis])        # > 0: in front of the face
    if not FACE_SNAP_M < ahead <= ROOM_TOLERANCE_M:     # within the face snap's reach: the face
        return on_face
    out = np.array(on_face, dtype=np.float64)
    out[axis] = c_alt[axis]
    return out


def _on_face(x: AreaLight, r: np.ndarray, lo: np.ndarray, hi: np.ndarray, c: np.ndarray
             ) -> tuple[AreaLight, str]:
    """A rect or disk ``x`` within :data:`FACE_SNAP_M` and :data:`FACE_SNAP_DEG` of a face of the
    box put on it (centre on the face, emission along its inward normal, a rect's edges along the
    room's axes when within the angle), and one line saying so; ``x`` and "" otherwise."""
    if x.shape not in ("rect", "disk") or "ball_on_face" in x.flags:
        return x, ""
    n_room = r.T @ x.emission_direction
    dist = np.concatenate([c - lo, hi - c])           # to the faces x-, y-, z-, x+, y+, z+
    unresolved = "unresolved" in (x.custom or {}).get("unsure", ())
    cos_lim = np.cos(np.radians(UNRESOLVED_SNAP_DEG if unresolved else FACE_SNAP_DEG))
    best = None
    for k in range(6):
        axis = k % 3
        inward = 1.0 if k < 3 else -1.0
        near = -ROOM_TOLERANCE_M <= dist[k] <= FACE_SNAP_M     # behind the face: moved onto it in any case
        if near and n_room[axis] * inward >= cos_lim and (best is None or abs(dist[k]) < abs(dist[best])):
            best = k
    if best is None:
        return x, ""
    axis, inward, on_face = _face_point(c, lo, hi, best)
    tilt = float(np.degrees(np.arccos(np.clip(n_room @ inward, -1.0, 1.0))))
    n = r @ inward
    ex_room = r.T @ x.x_axis
    ex_room = normalised(ex_room - (ex_room @ inward) * inward)
    others = [a for a in range(3) if a != axis]
    j = max(others, key=lambda a: abs(ex_room[a]))
    turn = float(np.degrees(np.arccos(np.clip(abs(ex_room[j]), -1.0, 1.0))))
    ex = r[:, j] * np.sign(ex_room[j]) if turn <= FACE_SNAP_DEG else r @ ex_room   # the texture keeps its way up
    ey = np.cross(-n, ex)                             # (x, y, -n) right-handed
    on_face, scale = _along_views(x, r, c, on_face, axis)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ex, ey, -n, r @ on_face
    snapped = dataclasses.replace(x, world_from_light=m, width=float(x.width) * scale, height=float(x.height) * scale,
                                  radius=float(x.radius) * scale,
                                  flags=tuple(dict.fromkeys((*x.flags, "on_face", *(("moved_inside_room",)
                                                                                     if dist[best] < SNAP_INSET_M else ())))),
                                  custom={**x.custom, "on_face": {"moved_m": float(abs(dist[best])), "tilt_deg": tilt,
                                                                  "turn_deg": turn if turn <= FACE_SNAP_DEG else 0.0,
                                                                  "extent_scale": scale}})
    side = "behind" if dist[best] < 0 else "in front of"
    return snapped, (f"{x.name or x.shape} ({x.describe()}) put on a room face ({abs(dist[best]) * 100:.1f} cm {side} "
                     f"it, tilted {tilt:.1f} degrees): moved {np.linalg.norm(on_face - c) * 100:.1f} cm"
                     + (" inside the reconstructed room (it lay behind a fitted surface)" if dist[best] < 0 else ""))


def _along_views(x: AreaLight, r: np.ndarray, c: np.ndarray, on_face: np.ndarray, axis: int
                 ) -> tuple[np.ndarray, float]:
    """Where a light fitted at ``c`` (room frame) lies on the face plane ``on_face[axis]``, and
    the factor on its extent: the light is the cross-section of the cone of rays from the capture
    positions, so it moves along the line from their centroid (``stats["view_centroid"]``, as
    the rays that hit it see it) and its extent scales with the distance along that line (family
    seed 1 at 512 px: a 1.65 m^2 flush panel fitted 9 cm above its ceiling, tilted 8 degrees,
    12.6 cm off along the line from the probes). Without the centroid: along the light's normal,
    the extent scaled by the views' distance from its plane (``stats["view_depth_m"]``)."""
    v = x.stats.get("view_centroid")
    if v is not None:
        v = r.T @ np.asarray(v, dtype=np.float64)
        denom = float(c[axis] - v[axis])
        t = float((on_face[axis] - v[axis]) / denom) if abs(denom) > 1e-9 else 0.0
        if t > 0:
            p = v + t * (c - v)
            p[axis] = on_face[axis]
            return p, t
    depth = float(x.stats.get("view_depth_m") or 0.0)
    moved = float((r @ (on_face - c)) @ x.emission_direction)      # towards the views: > 0
    return on_face, ((depth - moved) / depth if depth > 0 and 0 < depth - moved else 1.0)
