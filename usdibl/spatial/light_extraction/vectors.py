"""Small vector helpers of light extraction: unit vectors, plane frames, a light's axes and outline."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Relative difference of width and height under which a rectangle counts as square, so its
#: width goes along the side nearer world X (1e-3: a millimetre on a metre-sized light, far
#: below the fit's precision, so the choice is stable run to run).
SQUARE_TIE = 1e-3

#: Points on a disk's outline tested against the grid border (16: every 22.5 degrees; the
#: border test is a voxel wide, so a coarse outline suffices).
DISK_OUTLINE_POINTS = 16


def normalised(v: ArrayLike) -> NDArray[np.float64]:
    """Unit vectors along the last axis (zero vectors stay zero)."""
    a = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a / np.where(n > 0, n, 1.0)


def perp_frame(n: NDArray) -> tuple[NDArray, NDArray]:
    """Two unit vectors (u, v) with (u, v, n) right-handed, continuous in n near a reference."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = normalised(np.cross(a, n))
    v = np.cross(n, u)
    return u, v


def tilted_frame(n0: NDArray, u0: NDArray, v0: NDArray, a: float, b: float) -> tuple[NDArray, NDArray, NDArray]:
    """Normal n0 tilted by (a, b) along (u0, v0), and an in-plane frame that follows it smoothly."""
    n = normalised(n0 + a * u0 + b * v0)
    u = normalised(u0 - np.dot(u0, n) * n)
    v = np.cross(n, u)
    return n, u, v


def canonical_axes(ex: NDArray, ey: NDArray, n: NDArray, w: float, hgt: float
                    ) -> tuple[NDArray, NDArray, float, float]:
    """Width along the longer side (on a tie within :data:`SQUARE_TIE`, the side closer to world X); x's
    largest component positive; y = (-n) x x, so (x, y, -n) is right-handed."""
    tie = abs(hgt - w) <= SQUARE_TIE * max(w, hgt, 1e-12)
    if (hgt > w and not tie) or (tie and abs(ey[0]) > abs(ex[0]) + 1e-9):
        ex, ey, w, hgt = ey, ex, hgt, w
    j = int(np.argmax(np.abs(ex)))
    if ex[j] < 0:
        ex = -ex
    ex = normalised(ex - np.dot(ex, n) * n)
    return ex, normalised(np.cross(-n, ex)), w, hgt


def sphere_frame() -> tuple[NDArray, NDArray, NDArray]:
    """A sphere emits everywhere: identity frame (normal = -Z, local -Z)."""
    return np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


def outline(shape: str, centre: NDArray, ex: NDArray, ey: NDArray, w: float, hgt: float, radius: float) -> NDArray:
    """World points on a light's outline: a rect's corners, points on a disk's rim, a sphere's six poles."""
    if shape == "rect":
        return np.array([centre + sx * 0.5 * w * ex + sy * 0.5 * hgt * ey for sx in (-1, 1) for sy in (-1, 1)])
    if shape == "disk":
        return np.array([centre + radius * (math.cos(a) * ex + math.sin(a) * ey)
                         for a in np.linspace(0, 2 * math.pi, DISK_OUTLINE_POINTS, endpoint=False)])
    return centre[None] + radius * np.vstack([np.eye(3), -np.eye(3)])

