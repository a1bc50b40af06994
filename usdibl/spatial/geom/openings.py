"""Openings: windows and doors cut into the room's faces.

Where the reprojected samples on a room face disagree (rays through an opening see the far
field by direction, not one surface point; :mod:`usdibl.spatial.reproject` finds them), the
face is re-tessellated around the opening so that a renderer's rays leave the model there.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .meshes import ROOM_FACE_OF, face_frame, room_face_mesh
from .model import SceneGeometry

__all__ = ["room_face_params", "with_openings"]


def room_face_params(geometry: SceneGeometry, mesh_name: str, points: ArrayLike) -> NDArray[np.float64] | None:
    """(s, t) of world points in a room face's rectangle parameters, or None if not a room face."""
    face = ROOM_FACE_OF.get(mesh_name)
    if face is None or geometry.room_min is None:
        return None
    o, u, v = face_frame(geometry.room_min, geometry.room_max, face, True)
    q = np.asarray(points, dtype=np.float64) @ geometry.world_from_room
    return np.stack([(q - o) @ u / (u @ u), (q - o) @ v / (v @ v)], axis=-1)


def with_openings(geometry: SceneGeometry, openings: Mapping[str, Sequence[tuple[float, float, float, float]]]
                  ) -> SceneGeometry:
    """The geometry with openings (s0, s1, t0, t1 in face parameters) cut into room faces.

    Faces are re-tessellated around the openings (the rectangle is cut along every opening
    edge, the cells inside dropped), so a renderer's rays leave the model there and see the
    far field.
    """
    if not openings or geometry.room_min is None:
        return geometry
    lo, hi, r = geometry.room_min, geometry.room_max, geometry.world_from_room
    meshes = []
    listed = []
    for m in geometry.meshes:
        face = ROOM_FACE_OF.get(m.name)
        holes = list(openings.get(m.name, ())) if face and m.kind == "room" else []
        if not holes:
            meshes.append(m)
            continue
        meshes.append(room_face_mesh(lo, hi, r, face, holes, m.stats))
        o, u, v = face_frame(lo, hi, face, True)
        for s0, s1, t0, t1 in holes:
            c = np.array([o + s0 * u + t0 * v, o + s1 * u + t0 * v, o + s1 * u + t1 * v, o + s0 * u + t1 * v])
            listed.append({"mesh": m.name, "corners": (c @ r.T).tolist(), "st": [s0, s1, t0, t1],
                           "area": float(np.linalg.norm(u) * np.linalg.norm(v) * (s1 - s0) * (t1 - t0)),
                           "normal_out": (-np.cross(u, v) / np.linalg.norm(np.cross(u, v)) @ r.T).tolist()})
    stats = {**dict(geometry.stats), "openings": len(listed)}
    return replace(geometry, meshes=tuple(meshes), openings=tuple(geometry.openings) + tuple(listed), stats=stats)
