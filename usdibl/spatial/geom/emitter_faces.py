"""Room faces that the extracted emitters place: a face fitted in front of the room's flush lights.

A flush panel's centre is found by triangulating its bright rays from many capture positions: to
a centimetre or two, independently of the room fit. A room face fitted *in front of* several such
panels that face into the room through it cannot be the room's surface: every probe that saw the
panels saw through it. The usual cause is a side the points support weakly (a ceiling placed at a
handful of depth-from-focus points near the top capture positions, or at the image sweep's
nearest clear minimum), and the usual consequence is worse than a wrong face: the stage then
drops the lights as outside the room, or moves them onto the wrong face.

:func:`faces_behind_emitters` moves such a face *outwards* to the plane of the panels when

1. at least :data:`MIN_EMITTERS` planar emitters (rect, disk) face into the room through it
   (emission within ``max_tilt_deg`` of the face's inward normal) with their centres behind it and
   over it (inside the face's extent on the other two axes);
2. they agree on the plane: at least :data:`MIN_EMITTERS` of them lie within
   :data:`AGREE_M` of their median offset (the new face is the median of those);
3. the face is weak: the fit named it unsupported (no plane there) or its plane's points per
   square metre are under :data:`WEAK_DENSITY_SHARE` of the room's.

It never moves a face inwards (a hanging lamp and a flush one are the same rays) and never moves a
well-supported face (lights behind a real wall are seen through an opening: the far field's, or
the extraction's problem, not the wall's). Every move is recorded.

Notes
-----
The data the constants come from (quick sizes of the room family, seeds 0 - 23, and the issue-15
take family of usdibl_samples.lit_room_video, seeds 0 - 7, test sizes; fifth session):

- the family's extracted planar lights facing a face lie at most 1.2 cm behind their fitted face
  (seed 8's flush panel; the face snap puts it on the face): none is 3 cm or more behind, so the
  rule moves no face of the family;
- in 7 of the 8 takes the ceiling was fitted in front of the four ceiling panels: at 2.07 m with
  30 - 49 points of support where the panels lie at 2.79 - 2.85 m (takes 3, 6, 7: every light
  dropped as outside the room), or 0.5 - 6 cm in front of them, placed by the image sweep with
  no plane (takes 0, 1, 2, 4, 5); the panels' median height lies within 1 cm of the true ceiling
  in all eight;
- the points per square metre of a face's plane, as a share of the room's: see
  :data:`WEAK_DENSITY_SHARE`.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .meshes import FACE_DIRS, ROOM_FACE_NAMES, ROOM_FACE_OF, ROOM_FACES, room_face_mesh
from .model import SceneGeometry

__all__ = ["MIN_EMITTERS", "AGREE_M", "WEAK_DENSITY_SHARE", "EMITTER_TILT_DEG", "faces_behind_emitters",
           "face_density_share"]

#: At least this many planar emitters must agree on a face's plane (one panel's centre is a single
#: triangulation; two that agree are evidence the fit of a weak face does not outweigh).
MIN_EMITTERS = 2
#: Emitters agree on a plane when they lie within this of their median offset, metres: the take
#: family's four ceiling panels lie within 0.6 - 2.1 cm of their median (seeds 0 - 7), and the
#: median within 1 cm of the true ceiling in every take; 3 cm is also the lights' face snap
#: (light_extraction.room.FACE_SNAP_M), which then seats them on the new face.
AGREE_M = 0.03
#: A face is weak when its plane's points per square metre are under this share of the room's
#: (:func:`face_density_share`). The room family's chosen planes (quick sizes, seeds 0 - 23),
#: lowest first: seed 2's ceiling 0.05 (unsure, 9 cm off), its +Z wall 0.11 (1.4 m inside before
#: the image sweep), seed 4's -Z wall 0.12 (3.2 m inside, unsure), seed 12's -Z wall 0.12, seed
#: 23's ceiling 0.13 (7 cm off); every other 0.2 or more. The take family's ceilings fitted in
#: front of their panels: 0.04 - 0.10, or no plane. 0.11 lies between; a weak face moves only
#: with the panels' agreement besides.
WEAK_DENSITY_SHARE = 0.11
#: An emitter faces into the room through a face when its emission lies within this of the
#: face's inward normal, degrees (the lights' face snap, light_extraction.room.FACE_SNAP_DEG;
#: the stage passes that constant).
EMITTER_TILT_DEG = 15.0

#: room_box's side names (``xmin``) of the mesh faces (``xneg``).
_BOX_SIDE = {"xneg": "xmin", "xpos": "xmax", "yneg": "ymin", "ypos": "ymax", "zneg": "zmin", "zpos": "zmax"}


def face_density_share(room_stats: Mapping[str, Any], face: str, lo: NDArray, hi: NDArray) -> float:
    """Points per square metre of the plane chosen for ``face`` (a mesh face name, ``ypos``) as a
    share of the room's (the chosen planes' support over the box's area); 0 for a side no plane
    supports."""
    evidence = room_stats.get("face_evidence", {})
    if _BOX_SIDE[face] in room_stats.get("unsupported", ()):
        return 0.0
    ext = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    area = {a: float(np.prod(np.delete(ext, a))) for a in range(3)}
    support = {}
    for f in ROOM_FACES:
        ev = evidence.get(_BOX_SIDE[f], {})
        tried, chosen = ev.get("tried", []), ev.get("chosen")
        if chosen is None or not tried or _BOX_SIDE[f] in room_stats.get("unsupported", ()):
            support[f] = 0.0
            continue
        best = min(tried, key=lambda t: abs(float(t.get("offset", np.inf)) - float(chosen)))
        support[f] = float(best.get("support", 0))
    room_density = sum(support.values()) / max(2.0 * sum(area.values()), 1e-9)
    if room_density <= 0.0:
        return 0.0
    return support[face] / max(area[FACE_DIRS[face][0]], 1e-9) / room_density


def _face_offers(c: NDArray, d: NDArray, planar: NDArray, lo: NDArray, hi: NDArray, face: str,
                 cos_tilt: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The emitters behind ``face`` facing in through it, and their offsets along its axis."""
    axis, sign = FACE_DIRS[face]
    others = [a for a in range(3) if a != axis]
    at = hi[axis] if sign > 0 else lo[axis]
    facing = -sign * d[:, axis] >= cos_tilt                       # emits along the inward normal
    behind = sign * (c[:, axis] - at) > 0.0
    over = np.all((c[:, others] > lo[others]) & (c[:, others] < hi[others]), axis=1)
    idx = np.flatnonzero(planar & facing & behind & over)
    return idx, c[idx, axis]


def faces_behind_emitters(geometry: SceneGeometry, centres: ArrayLike, directions: ArrayLike, planar: ArrayLike,
                          names: Sequence[str] | None = None, *, max_tilt_deg: float = EMITTER_TILT_DEG
                          ) -> tuple[SceneGeometry, list[dict[str, Any]]]:
    """Move each weak room face fitted in front of agreeing planar emitters out to their plane.

    Parameters
    ----------
    geometry : SceneGeometry
        The fitted geometry (its room box, ``stats["room"]`` and the six room-face meshes).
    centres, directions : (N, 3) array_like
        World centres and unit emission directions of the extracted lights.
    planar : (N,) array_like of bool
        Rects and disks (spheres carry no plane).
    names : sequence of str, optional
        The lights' names, for the record.
    max_tilt_deg : float
        How far an emitter's emission may lie from the face's inward normal.

    Returns
    -------
    geometry : SceneGeometry
        The same geometry, or a copy with the moved faces (all six room meshes rebuilt on the new
        box, their stats kept) and ``stats["room"]["faces_from_emitters"]``.
    moves : list of dict
        One record per moved face: ``face``, ``from_m``, ``to_m``, ``emitters``, ``density_share``.
    """
    if geometry.room_min is None or geometry.room_max is None:
        return geometry, []
    c_w = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    if not len(c_w):
        return geometry, []
    r = np.asarray(geometry.world_from_room, dtype=np.float64).reshape(3, 3)
    c, d = c_w @ r, np.asarray(directions, dtype=np.float64).reshape(-1, 3) @ r   # room frame
    flat = np.asarray(planar, dtype=bool).reshape(-1)
    names = list(names) if names is not None else [f"light_{i}" for i in range(len(c))]
    lo, hi = np.array(geometry.room_min, dtype=np.float64), np.array(geometry.room_max, dtype=np.float64)
    room_stats = geometry.stats.get("room", {})
    cos_tilt = float(np.cos(np.radians(max_tilt_deg)))
    moves = []
    for face in ROOM_FACES:
        idx, off = _face_offers(c, d, flat, lo, hi, face, cos_tilt)
        if len(idx) < MIN_EMITTERS:
            continue
        agree = np.abs(off - np.median(off)) <= AGREE_M
        share = face_density_share(room_stats, face, lo, hi)
        if agree.sum() < MIN_EMITTERS or share >= WEAK_DENSITY_SHARE:
            continue
        axis, sign = FACE_DIRS[face]
        new = float(np.median(off[agree]))
        old = float(hi[axis] if sign > 0 else lo[axis])
        (hi if sign > 0 else lo)[axis] = new
        moves.append({"face": ROOM_FACE_NAMES[face], "from_m": old, "to_m": new, "moved_m": abs(new - old),
                      "emitters": [names[i] for i in idx[agree]], "density_share": share})
    if not moves:
        return geometry, []
    meshes = tuple(
        room_face_mesh(lo, hi, r, ROOM_FACE_OF[m.name],
                       (), {k: v for k, v in m.stats.items() if k not in ("normal", "face", "openings")})
        if m.kind == "room" and m.name in ROOM_FACE_OF else m
        for m in geometry.meshes)
    stats = {**geometry.stats, "room": {**room_stats, "faces_from_emitters": moves}}
    return dataclasses.replace(geometry, meshes=meshes, room_min=lo, room_max=hi, stats=stats), moves
