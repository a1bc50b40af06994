"""Openings in room faces: regions where the reprojected samples disagree (windows, doors)."""
from __future__ import annotations

import logging
import math
from typing import Sequence

import numpy as np

from ..geometry import ROOM_FACE_OF, SceneGeometry, face_frame, room_face_params
from .atlas import MeshAtlas
from .gather import SurfaceTexture

__all__ = ["find_openings"]

log = logging.getLogger("usdibl.spatial.reproject")

#: Fewest chart texels seen from ``min_probes`` positions for a face to be judged (16: a 4 x 4
#: patch; fewer say nothing about a window).
MIN_JUDGED_TEXELS = 16

#: A cell is inconsistent when more than half its texels are.
BAD_CELL_SHARE = 0.5


def find_openings(geometry: SceneGeometry, atlases: Sequence[MeshAtlas], textures: Sequence[SurfaceTexture], *,
                  min_spread: float = 0.45, min_probes: int = 3, min_area: float = 0.1, cell: float = 0.1,
                  min_fill: float = 0.6) -> dict[str, list[tuple[float, float, float, float]]]:
    """Openings in room faces: regions where the reprojected samples disagree.

    A texel of a room face is *inconsistent* when samples from at least ``min_probes``
    capture positions reached it and their robust spread of ln luminance exceeds
    ``min_spread`` (a factor of e^0.45 = 1.57): a real Lambertian surface gives every
    position the same radiance, while rays through a window see the far field by direction.
    Inconsistent texels are gathered on a ``cell`` grid in the face's (s, t) parameters,
    opened and closed (3x3), and each connected region of at least ``min_area`` that fills
    ``min_fill`` of its bounding rectangle becomes a rectangular opening.

    Returns
    -------
    dict mesh name -> list of (s0, s1, t0, t1)
    """
    from scipy import ndimage

    out: dict[str, list[tuple[float, float, float, float]]] = {}
    if geometry.room_min is None:
        return out
    for a, tex in zip(atlases, textures):
        if a.kind != "room":
            continue
        mask = a.chart & (tex.probes >= min_probes)
        if mask.sum() < MIN_JUDGED_TEXELS:
            continue
        st = room_face_params(geometry, a.name, a.texel_world[mask].astype(np.float64))
        if st is None:
            continue
        bad = tex.spread[mask] > min_spread
        o, u, v = face_frame(geometry.room_min, geometry.room_max, ROOM_FACE_OF[a.name], True)
        lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
        nu, nv = max(2, int(math.ceil(lu / cell))), max(2, int(math.ceil(lv / cell)))
        iu = np.clip((st[:, 0] * nu).astype(int), 0, nu - 1)
        iv = np.clip((st[:, 1] * nv).astype(int), 0, nv - 1)
        tot = np.zeros((nv, nu))
        nbad = np.zeros((nv, nu))
        np.add.at(tot, (iv, iu), 1.0)
        np.add.at(nbad, (iv, iu), bad.astype(float))
        grid = (tot > 0) & (nbad > BAD_CELL_SHARE * tot)
        grid = ndimage.binary_opening(grid, structure=np.ones((3, 3)))
        grid = ndimage.binary_closing(grid, structure=np.ones((3, 3)))
        lab, nlab = ndimage.label(grid)
        holes = []
        for k, sl in enumerate(ndimage.find_objects(lab), start=1):
            if sl is None:
                continue
            region = lab[sl] == k
            area = float(region.sum()) * (lu / nu) * (lv / nv)
            if area < min_area or region.mean() < min_fill:
                continue
            tj, si = sl
            holes.append((si.start / nu, si.stop / nu, tj.start / nv, tj.stop / nv))
        if holes:
            out[a.name] = holes
            log.info("opening(s) in %s: %s", a.name, [tuple(round(x, 3) for x in h) for h in holes])
    return out

