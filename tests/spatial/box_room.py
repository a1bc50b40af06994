"""Analytic box rooms shared by the geometry tests (not a test module).

The room and its furniture are axis-aligned boxes, so every ray's first surface is exact
(the slab method); the faces carry soft checker textures so that the probe-image sweeps and
stereo have something to match. Depth-from-focus stand-ins are uniform points on chosen faces.
"""
from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from usdibl.spatial.geometry import SOURCE_FOCAL, PointCloud


def box_hit(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, inside: bool
            ) -> tuple[np.ndarray, np.ndarray]:
    """Distance along rays ``o + t d`` to the box [lo, hi] and the axis of the face met: with
    ``inside`` where the rays leave it, else where they enter it (inf: missed or behind)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
    tmax = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2))
    if inside:
        return tmax.min(axis=1), np.argmin(tmax, axis=1)
    tn, tf = tmin.max(axis=1), tmax.min(axis=1)
    return np.where((tn <= tf) & (tn > 0), tn, np.inf), np.argmax(tmin, axis=1)


def face_shading(hit: np.ndarray, axis: np.ndarray, d: np.ndarray,
                 texture: Callable[[str, np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    """Radiance of rays ``d`` at their hits ``hit`` on the inside of a box room, ``axis`` the hit
    face's axis: ``texture(face, u, v)`` with face ``"xpos"`` .. ``"zneg"`` (the wall the ray
    travels towards) and (u, v) the hit's other two coordinates in axis order."""
    lum = np.zeros(len(hit))
    for a in range(3):
        others = [k for k in range(3) if k != a]
        for sign, name in ((1, "pos"), (-1, "neg")):
            m = (axis == a) & (np.sign(d[:, a]) == sign)
            lum[m] = texture(f"{'xyz'[a]}{name}", hit[m, others[0]], hit[m, others[1]])
    return lum


def soft_checker(base: float, period: float, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Radiance ``base`` x (0.4 ... 1.6) in soft checkers of ``period`` metres over in-plane u, v."""
    w = 0.5 * (1 + np.tanh(3 * np.sin(2 * np.pi * u / period) * np.sin(2 * np.pi * v / period)))
    return base * (0.4 + 1.2 * w)


def face_points(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, faces: Iterable[tuple[int, float]],
                n: int) -> list[np.ndarray]:
    """``n`` uniform points on each face (axis, value) of the box [lo, hi], in the order given."""
    pts = []
    for axis, val in faces:
        p = rng.uniform(lo, hi, (n, 3))
        p[:, axis] = val
        pts.append(p)
    return pts


def focal_cloud(p: np.ndarray, rgb: float = 0.0) -> PointCloud:
    """Points as depth-from-focus points (grey ``rgb``, zero spread)."""
    return PointCloud(p, np.full((len(p), 3), rgb, np.float32), np.full(len(p), SOURCE_FOCAL, np.int8),
                      np.zeros(len(p), np.float32))


def world_xmax(g) -> float:
    """The fitted room box's largest world x."""
    r = np.asarray(g.world_from_room)
    corners = np.array([[(g.room_min, g.room_max)[(k >> a) & 1][a] for a in range(3)] for k in range(8)]) @ r.T
    return float(corners[:, 0].max())
