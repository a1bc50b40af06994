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

__all__ = ["ROOM_TOLERANCE_M", "SNAP_INSET_M", "outside_room", "lights_inside_room"]

#: How far outside the room box a light's centre may lie, metres (0.1: the box is estimated
#: from surfaces to a few centimetres, and a flush light's centre lies on the ceiling).
ROOM_TOLERANCE_M = 0.1
#: A kept light that lies outside the box (within the tolerance) or closer than this to a face
#: is moved inside, to this distance from the face (sphere lights: their radius more), metres.
#: Left behind the fitted ceiling, a flush panel emits into the ceiling mesh's back and lights
#: nothing in a renderer (the take of usdibl_samples.lit_room_video: a key light 5 cm above its
#: fitted ceiling); 2 mm is where the family's flush lights hang below their ceiling.
SNAP_INSET_M = 0.002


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
        if out > ROOM_TOLERANCE_M:
            dropped.append(f"{x.name or x.shape} ({x.describe()}) dropped: {out:.2f} m outside the reconstructed room")
            continue
        moved, line = _snap_inside(x, r, lo, hi, c)
        if line:
            dropped.append(line)
        kept.append(moved)
    return kept, dropped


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
