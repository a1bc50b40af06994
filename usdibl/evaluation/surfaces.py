"""The reconstructed room against the true one: surface distances and wall radiance.

:func:`geometry_error` measures how far the reconstructed meshes of a stage lie from the room's
true surfaces (and back: coverage); :func:`wall_texture_error` looks at the walls, floor and
ceiling head-on through the stage and compares the radiance seen with the truth textures.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5 (scene geometry and its reprojected radiance).
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights

__all__ = ["geometry_error", "wall_texture_error"]

#: points sampled on the reconstruction for the truth -> reconstruction distance (nearest
#: sample stands in for the nearest triangle: at this density the spacing is ~1 cm in the room)
_DENSE_SAMPLES = 200_000
#: margin around a wall's openings (fraction of the wall's width / height) left out of the
#: texture comparison: the reprojection blurs the opening's edge
_HOLE_MARGIN = 0.05
#: margin around a light's rectangle (m) left out: the light's own glow on the wall
_LIGHT_MARGIN = 0.15
#: how far below and above a light (m, along Y) the margin reaches: its hot spot on the ceiling
_LIGHT_REACH_Y = 1.0
#: margin around a box of furniture (m): the surface behind or under it is occluded
_BOX_MARGIN = 0.1
#: luminance floor under the truth texture in a relative error (radiance units)
_Y_FLOOR = 1e-6


def _rect_distance(points: np.ndarray, rects) -> np.ndarray:
    """Distance of points to the nearest of the rectangles (origin, u, v)."""
    best = np.full(len(points), np.inf)
    for o, u, v in rects:
        a = np.clip((points - o) @ u / (u @ u), 0, 1)
        b = np.clip((points - o) @ v / (v @ v), 0, 1)
        q = o + a[:, None] * u + b[:, None] * v
        best = np.minimum(best, np.linalg.norm(points - q, axis=1))
    return best


def _sample_mesh(points: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform by area on a triangle mesh."""
    t = points[faces]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    if area.sum() <= 0:
        return np.zeros((0, 3))
    k = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return (1 - s)[:, None] * t[k, 0] + (s * (1 - r2))[:, None] * t[k, 1] + (s * r2)[:, None] * t[k, 2]


def _triangulate(meshes) -> tuple[np.ndarray, np.ndarray]:
    """All meshes' points (N, 3) and their polygons fanned into triangles (T, 3)."""
    pts = np.concatenate([m["points"] for m in meshes])
    offs = np.cumsum([0] + [len(m["points"]) for m in meshes])
    faces = []
    for m, o in zip(meshes, offs[:-1]):
        c, idx = m["counts"], m["indices"]
        starts = np.concatenate([[0], np.cumsum(c)[:-1]])
        for s_, n_ in zip(starts, c):
            for k in range(1, n_ - 1):
                faces.append((o + idx[s_], o + idx[s_ + k], o + idx[s_ + k + 1]))
    return pts, np.asarray(faces, dtype=np.int64)


def _stats(d: np.ndarray) -> dict[str, float]:
    return {"median_m": float(np.median(d)), "p90_m": float(np.percentile(d, 90)), "mean_m": float(d.mean())}


def geometry_error(room, stage_path: str | os.PathLike, *, samples: int = 20000, seed: int = 0) -> dict[str, Any]:
    """Distances between the reconstructed meshes of a stage and the room's true surfaces.

    ``reconstructed_to_truth``: from points uniform by area on the reconstructed meshes to the
    nearest true surface (median, 90th percentile, mean); ``truth_to_reconstructed``: from
    points on the true surfaces to the nearest reconstructed triangle's plane patch (coverage;
    approximated by the nearest sample point on the reconstruction).
    """
    from scipy.spatial import cKDTree

    from ..usd.read import read_meshes

    rng = np.random.default_rng(seed)
    meshes = [m for m in read_meshes(stage_path) if m["reprojected"]]
    pts, faces = _triangulate(meshes)
    p = _sample_mesh(pts, faces, samples, rng)
    d = _rect_distance(p, [(s.rect.origin, s.rect.u, s.rect.v) for s in room.surfaces])
    # truth -> reconstruction
    tp = []
    areas = np.array([s.rect.width * s.rect.height for s in room.surfaces])
    for s, n_ in zip(room.surfaces, rng.multinomial(samples, areas / areas.sum())):
        a, b = rng.random(n_), rng.random(n_)
        tp.append(s.rect.point(a, b))
    tp = np.concatenate(tp)
    dense = _sample_mesh(pts, faces, _DENSE_SAMPLES, rng)
    back, _ = cKDTree(dense).query(tp)
    return {"reconstructed_to_truth": _stats(d), "truth_to_reconstructed": _stats(back),
            "meshes": len(meshes), "triangles": int(len(faces)), "samples": samples}


def _visible_grid(room, s, spacing: float, inset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid points (a, b, P) on surface ``s``, away from its openings, the lights and the furniture."""
    r = s.rect
    ns = max(2, int(r.width / spacing))
    nt = max(2, int(r.height / spacing))
    a = np.linspace(inset / r.width, 1 - inset / r.width, ns)
    b = np.linspace(inset / r.height, 1 - inset / r.height, nt)
    A, B = np.meshgrid(a, b)
    A, B = A.ravel(), B.ravel()
    keep = np.ones(len(A), bool)
    m = _HOLE_MARGIN
    for s0, s1, t0, t1 in s.holes:
        keep &= ~((A > s0 - m) & (A < s1 + m) & (B > t0 - m) & (B < t1 + m))
    P = r.point(A, B)
    reach = [0, _LIGHT_REACH_Y, 0]
    for light in room.lights:
        lo = light.rect.corners.min(axis=0) - _LIGHT_MARGIN
        hi = light.rect.corners.max(axis=0) + _LIGHT_MARGIN
        keep &= ~np.all((P > lo - reach) & (P < hi + reach), axis=1)
    # boxes standing in front (the floor under the table, the wall behind the cabinet)
    for box in room.boxes:
        keep &= ~np.all((P > box.lo - _BOX_MARGIN) & (P < box.hi + _BOX_MARGIN), axis=1)
    return A[keep], B[keep], P[keep]


def wall_texture_error(room, stage_path: str | os.PathLike, *, spacing: float = 0.1, inset: float = 0.15,
                       offset: float = 0.05, threads: int | None = None, working_space: str = WORKING_SPACE
                       ) -> dict[str, Any]:
    """Reconstructed radiance of the room's walls, floor and ceiling against the truth textures.

    A grid of points (``spacing``) on every room surface, ``inset`` from its edges, away from the
    window and from under the lights, is looked at head-on from ``offset`` in front of it
    through the USD stage (``usdibl_hydra.radiance_along``, first hit, no noise); the truth is
    the surface's baked texture there. Returns per surface and overall the median and mean
    relative luminance error and the mean relative error of the surface's mean radiance.
    """
    from usdibl_hydra import radiance_along

    from usdibl_samples.room import sample_texture

    w = luminance_weights(working_space)
    per = {}
    all_err = []
    for s in room.surfaces:
        if s.group != "room":
            continue
        A, B, P = _visible_grid(room, s, spacing, inset)
        if not len(P):
            continue
        n = s.rect.normal
        origins = P + offset * n
        L = radiance_along(os.fspath(stage_path), origins, np.broadcast_to(-n, P.shape).copy(), spp=1,
                           max_depth=1, threads=threads)
        T = sample_texture(s.texture, A, B)
        ya, yb = T @ w, L @ w
        e = np.abs(yb - ya) / np.maximum(ya, _Y_FLOOR)
        per[s.name] = {"points": int(len(P)), "median": float(np.median(e)), "mean": float(e.mean()),
                       "mean_radiance_error": float(abs(yb.mean() - ya.mean()) / ya.mean())}
        all_err.append(e)
    allv = np.concatenate(all_err) if all_err else np.zeros(1)
    return {"surfaces": per, "median": float(np.median(allv)), "mean": float(allv.mean()),
            "p90": float(np.percentile(allv, 90)), "spacing": spacing, "inset": inset}
