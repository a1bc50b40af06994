"""One light, not its fragments: coplanar rect lights that touch or overlap become one.

A large soft box seen from a few positions can be grown as several regions (its cone breaks up
where the rays thin out), each fitted as a rect on the same plane. :func:`merge_fragments`
joins accepted rects that lie on one plane (normals within :data:`MERGE_NORMAL_DEG`, each centre
within :data:`MERGE_PLANE_VOXELS` of the other's plane), whose footprints overlap or leave a gap
of at most :data:`MERGE_GAP_VOXELS`, and whose radiances agree within :data:`MERGE_RADIANCE`:
the union's bounding rectangle in the larger light's frame, its texture sampled from the
fragments (texels between them take the nearest fragment's), energy and samples summed, the
others' seeds recorded, flagged ``merged``.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from ..light import AreaLight

__all__ = ["merge_fragments", "MERGE_NORMAL_DEG", "MERGE_PLANE_VOXELS", "MERGE_GAP_VOXELS", "MERGE_RADIANCE"]

#: Fragments of one emitter: normals within 10 degrees (the plane fits of one panel agree to a
#: few), centres within 2 voxels of each other's plane, a gap of at most 2 voxels between the
#: footprints, luminance within 30 % (a soft box's texture varies; two different lamps side by
#: side rarely agree that closely).
MERGE_NORMAL_DEG = 10.0
MERGE_PLANE_VOXELS = 2.0
MERGE_GAP_VOXELS = 2.0
MERGE_RADIANCE = 0.3


def _local(light: AreaLight, p: NDArray) -> NDArray:
    """(..., 2) coordinates of world points in a rect's (x, y) frame."""
    d = np.asarray(p, dtype=np.float64) - light.centre
    return np.stack([d @ light.x_axis / np.linalg.norm(light.x_axis), d @ light.y_axis / np.linalg.norm(light.y_axis)],
                    axis=-1)


def _joinable(a: AreaLight, b: AreaLight, h: float, weights: NDArray) -> bool:
    if a.shape != "rect" or b.shape != "rect":
        return False
    if float(np.dot(a.emission_direction, b.emission_direction)) < math.cos(math.radians(MERGE_NORMAL_DEG)):
        return False
    d = b.centre - a.centre
    if max(abs(float(d @ a.emission_direction)), abs(float(d @ b.emission_direction))) > MERGE_PLANE_VOXELS * h:
        return False
    ya, yb = float(np.asarray(a.radiance) @ weights), float(np.asarray(b.radiance) @ weights)
    if not (ya > 0 and yb > 0) or abs(ya / yb - 1.0) > MERGE_RADIANCE:
        return False
    cb = _local(a, b.corners)                  # b's corners in a's frame: gap between the boxes
    gx = max(float(cb[:, 0].min()) - 0.5 * a.width, -0.5 * a.width - float(cb[:, 0].max()), 0.0)
    gy = max(float(cb[:, 1].min()) - 0.5 * a.height, -0.5 * a.height - float(cb[:, 1].max()), 0.0)
    return math.hypot(gx, gy) <= MERGE_GAP_VOXELS * h


def _union(group: Sequence[AreaLight], max_res: int) -> AreaLight:
    """The group as one rect: the union's bounding box in the largest light's frame."""
    base = max(group, key=lambda x: x.area)
    pts = np.concatenate([_local(base, x.corners) for x in group])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    w, hgt = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    ex, ey = base.x_axis / np.linalg.norm(base.x_axis), base.y_axis / np.linalg.norm(base.y_axis)
    centre = base.centre + 0.5 * (lo[0] + hi[0]) * ex + 0.5 * (lo[1] + hi[1]) * ey
    tex0 = np.asarray(base.texture)
    texel = max(base.width / max(tex0.shape[1], 1), base.height / max(tex0.shape[0], 1), 1e-6)
    nx, ny = (int(min(max(round(v / texel), 1), max_res)) for v in (w, hgt))
    u = (np.arange(nx) + 0.5) / nx * w - 0.5 * w
    v = 0.5 * hgt - (np.arange(ny) + 0.5) / ny * hgt             # row 0 at local +Y
    world = centre + u[None, :, None] * ex + v[:, None, None] * ey
    tex = np.zeros((ny, nx, 3), np.float32)
    best = np.full((ny, nx), np.inf)
    for x in group:
        q = _local(x, world)
        t = np.asarray(x.texture)
        out = np.hypot(np.maximum(np.abs(q[..., 0]) - 0.5 * x.width, 0), np.maximum(np.abs(q[..., 1]) - 0.5 * x.height, 0))
        col = np.clip(((q[..., 0] / max(x.width, 1e-9) + 0.5) * t.shape[1]).astype(int), 0, t.shape[1] - 1)
        row = np.clip(((0.5 - q[..., 1] / max(x.height, 1e-9)) * t.shape[0]).astype(int), 0, t.shape[0] - 1)
        take = out < best
        tex[take] = t[row[take], col[take]]
        best = np.minimum(best, out)
    m = np.array(base.world_from_light, dtype=np.float64)
    m[:3, 3] = centre
    others = [x for x in group if x is not base]
    return replace(base, world_from_light=m, width=w, height=hgt, radius=0.5 * math.hypot(w, hgt), texture=tex,
                   radiance=tex.reshape(-1, 3).astype(np.float64).mean(axis=0),
                   energy_share=float(sum(x.energy_share for x in group)),
                   sample_count=int(sum(x.sample_count for x in group)),
                   region_voxels=int(sum(x.region_voxels for x in group)),
                   merged_seeds=base.merged_seeds + tuple(tuple(float(c) for c in x.seed) for x in others)
                   + tuple(s for x in others for s in x.merged_seeds),
                   flags=tuple(dict.fromkeys(tuple(base.flags) + ("merged",))))


def merge_fragments(lights: Sequence[AreaLight], h: float, weights: NDArray, max_res: int
                    ) -> tuple[list[AreaLight], int]:
    """Join coplanar touching rects (see the module notes): the lights, and how many were joined."""
    groups: list[list[AreaLight]] = []
    for x in lights:
        hit = [g for g in groups if any(_joinable(x, y, h, weights) for y in g)]
        if not hit:
            groups.append([x])
            continue
        first = hit[0]
        first.append(x)
        for g in hit[1:]:
            first.extend(g)
            groups.remove(g)
    out = [g[0] if len(g) == 1 else _union(g, max_res) for g in groups]
    return out, sum(len(g) - 1 for g in groups)
