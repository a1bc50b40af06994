"""Mirror-ball (light probe) projection in the probe frame.

The camera looks at the ball along the probe's -Z; image right is +X, image up +Y. The ball's
centre pixel shows +Z (back toward the camera); its rim shows -Z.

Disc coordinates (x, y), r = |(x, y)| <= 1, are pixel offsets from the ball centre divided by
the ball's radius in pixels, with y up:  x = (col + 0.5 - cx) / R,  y = (cy - (row + 0.5)) / R.

Orthographic model (camera at infinity):
    n = (x, y, sqrt(1 - r^2)),  v = (0, 0, -1),  w = v - 2 (v . n) n
and the polar angle of w from +Z is 2 asin(r). The map is equal-area: d omega = 4 dA.

Perspective model (camera on +Z at distance d from the centre, ball radius 1, pinhole image of
the ball centred on the principal point): r = tan(beta) / tan(beta_max) with
beta_max = asin(1 / d); the ray v hits the sphere at P, n = P, w = v - 2 (v . n) n, and the
polar angle of w is phi(beta) = 2 asin(d sin beta) - beta. Directions within asin(1 / d) of -Z
are hidden behind the ball (the blind cone).

References
----------
Debevec, P. (1998). Rendering synthetic objects into real scenes. SIGGRAPH 98.
usdibl method notes, section 2.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .latlong import _float

__all__ = [
    "mirrorball_to_world",
    "world_to_mirrorball",
    "mirrorball_solid_angle",
    "blind_cone_half_angle",
    "pixel_to_disc",
    "disc_to_pixel",
    "mirrorball_origins",
    "mirrorball_pixel_sides",
]


def _check_distance(distance_over_radius: float | None) -> None:
    if distance_over_radius is not None and not distance_over_radius > 1.0:
        raise ValueError(f"distance_over_radius must be > 1 (camera outside the ball), got {distance_over_radius}")


def _view_and_normal(x, y, distance_over_radius):
    """Camera ray v and surface normal n for disc coordinates (NaN outside the disc)."""
    r2 = x * x + y * y
    inside = r2 <= 1.0
    if distance_over_radius is None:
        nz = np.sqrt(np.where(inside, 1.0 - r2, np.nan))
        n = np.stack([x, y, nz], axis=-1)
        v = np.zeros_like(n)
        v[..., 2] = -1.0
        return v, n
    d = float(distance_over_radius)
    tan_max = 1.0 / np.sqrt(d * d - 1.0)  # tan(asin(1/d))
    # pinhole ray through the image point, camera at C = (0, 0, d) looking down -Z
    vx, vy = x * tan_max, y * tan_max
    inv = 1.0 / np.sqrt(vx * vx + vy * vy + 1.0)
    v = np.stack([vx * inv, vy * inv, -inv], axis=-1)
    # ray-sphere: C + t v, |C + t v| = 1, nearest root
    b = d * v[..., 2]  # C . v
    disc = b * b - (d * d - 1.0)
    t = -b - np.sqrt(np.where(inside, np.maximum(disc, 0.0), np.nan))
    n = v * t[..., None]
    n[..., 2] += d
    return v, n


def mirrorball_to_world(x: ArrayLike, y: ArrayLike, distance_over_radius: float | None = None) -> NDArray[np.floating]:
    """Reflected directions (..., 3) in the probe frame for disc coordinates; NaN outside r > 1.

    Parameters
    ----------
    x, y : array_like
        Disc coordinates, x right, y up, the rim at r = 1.
    distance_over_radius : float or None
        Camera distance from the ball centre in ball radii; None is orthographic.
    """
    _check_distance(distance_over_radius)
    x, y = _float(x), _float(y)
    dtype = np.result_type(x, y)
    v, n = _view_and_normal(x.astype(np.float64), y.astype(np.float64), distance_over_radius)
    vn = np.sum(v * n, axis=-1, keepdims=True)
    w = v - 2.0 * vn * n
    return w.astype(dtype, copy=False)


def _perspective_phi(beta: NDArray[np.float64], d: float) -> NDArray[np.float64]:
    return 2.0 * np.arcsin(np.clip(d * np.sin(beta), -1.0, 1.0)) - beta


def world_to_mirrorball(d: ArrayLike, distance_over_radius: float | None = None) -> tuple[NDArray, NDArray]:
    """Disc coordinates (x, y) at which the probe shows directions d (..., 3), probe frame.

    Directions in the perspective blind cone map to the rim (r = 1); use
    :func:`blind_cone_half_angle` to mask them.
    """
    _check_distance(distance_over_radius)
    d = _float(d)
    dtype = d.dtype
    w = d.astype(np.float64)
    w = w / np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-300)
    theta = np.arccos(np.clip(w[..., 2], -1.0, 1.0))  # polar angle from +Z
    sin_az = np.hypot(w[..., 0], w[..., 1])
    safe = np.where(sin_az > 0, sin_az, 1.0)
    cos_phi = np.where(sin_az > 0, w[..., 0] / safe, 1.0)
    sin_phi = np.where(sin_az > 0, w[..., 1] / safe, 0.0)
    if distance_over_radius is None:
        r = np.sin(0.5 * theta)
    else:
        dd = float(distance_over_radius)
        beta_max = np.arcsin(1.0 / dd)
        # phi(beta) is increasing on [0, beta_max]; invert by Newton from a table start
        betas = np.linspace(0.0, beta_max, 4097)
        phis = _perspective_phi(betas, dd)
        beta = np.interp(theta, phis, betas)
        for _ in range(3):
            s = dd * np.sin(beta)
            dphi = 2.0 * dd * np.cos(beta) / np.sqrt(np.maximum(1.0 - s * s, 1e-12)) - 1.0
            beta = np.clip(beta - (_perspective_phi(beta, dd) - theta) / dphi, 0.0, beta_max)
        r = np.tan(beta) / np.tan(beta_max)
    return (r * cos_phi).astype(dtype, copy=False), (r * sin_phi).astype(dtype, copy=False)


def mirrorball_solid_angle(x: ArrayLike, y: ArrayLike, pixel_area: float, distance_over_radius: float | None = None) -> NDArray:
    """Solid angle (sr) covered by a disc-coordinate patch of area ``pixel_area`` at (x, y).

    Orthographic: exactly 4 * pixel_area (the map is equal-area). Perspective: by the
    Jacobian of the map, evaluated with central differences.
    """
    x, y = _float(x), _float(y)
    if distance_over_radius is None:
        return np.where(x * x + y * y <= 1.0, 4.0 * pixel_area, 0.0)
    h = 1e-5
    w0 = mirrorball_to_world(x, y, distance_over_radius)
    wx = mirrorball_to_world(x + h, y, distance_over_radius) - w0
    wy = mirrorball_to_world(x, y + h, distance_over_radius) - w0
    return np.nan_to_num(np.linalg.norm(np.cross(wx, wy), axis=-1) / (h * h)) * pixel_area


def mirrorball_pixel_sides(x: ArrayLike, y: ArrayLike, pixel_size: float,
                           distance_over_radius: float | None = None) -> tuple[NDArray, NDArray]:
    """Angular lengths (radians) of a square disc-coordinate pixel of side ``pixel_size`` at (x, y):
    its long side (along the ball's radius) and its short side (around it).

    Orthographic: the polar angle is theta = 2 asin(r), so a step dr turns the direction by
    2 dr / sqrt(1 - r^2) radially and by sin(theta) dr / r = 2 dr sqrt(1 - r^2) tangentially: the
    pixel is 1 / cos(theta / 2) times longer than sqrt(solid angle) along the radius (2.9 at 140
    degrees from +Z, 3.9 at 150, 5.8 at 160) and as much shorter across; their product is the solid
    angle, 4 pixel_size^2. Perspective: the singular values of the map's Jacobian (central
    differences), times ``pixel_size``. NaN outside the disc.
    """
    _check_distance(distance_over_radius)
    x, y = _float(x), _float(y)
    xf, yf = x.astype(np.float64), y.astype(np.float64)
    if distance_over_radius is None:
        c = np.sqrt(np.where(xf * xf + yf * yf <= 1.0, 1.0 - (xf * xf + yf * yf), np.nan))
        return 2.0 * pixel_size / np.maximum(c, 1e-12), 2.0 * pixel_size * c
    h = 1e-5
    w0 = mirrorball_to_world(xf, yf, distance_over_radius)
    jx = (mirrorball_to_world(xf + h, yf, distance_over_radius) - w0) / h
    jy = (mirrorball_to_world(xf, yf + h, distance_over_radius) - w0) / h
    a, b, cc = np.sum(jx * jx, -1), np.sum(jx * jy, -1), np.sum(jy * jy, -1)
    root = np.sqrt(np.maximum((a - cc) ** 2 + 4.0 * b * b, 0.0))
    return (np.sqrt(np.maximum(0.5 * (a + cc + root), 0.0)) * pixel_size,
            np.sqrt(np.maximum(0.5 * (a + cc - root), 0.0)) * pixel_size)


def blind_cone_half_angle(distance_over_radius: float | None) -> float:
    """Half-angle (radians) around -Z that the ball hides from a camera at distance d."""
    if distance_over_radius is None:
        return 0.0
    _check_distance(distance_over_radius)
    return float(np.arcsin(1.0 / distance_over_radius))


def pixel_to_disc(col: ArrayLike, row: ArrayLike, center_px: tuple[float, float], radius_px: float):
    """Disc coordinates of pixel-index positions (col, row) (pixel centres at +0.5)."""
    col, row = _float(col), _float(row)
    return (col + 0.5 - center_px[0]) / radius_px, (center_px[1] - (row + 0.5)) / radius_px


def disc_to_pixel(x: ArrayLike, y: ArrayLike, center_px: tuple[float, float], radius_px: float):
    """Continuous pixel coordinates (col, row) of disc coordinates (col = x*R + cx)."""
    x, y = _float(x), _float(y)
    return center_px[0] + x * radius_px, center_px[1] - y * radius_px


def mirrorball_origins(x: ArrayLike, y: ArrayLike, radius_m: float, distance_over_radius: float | None = None) -> NDArray:
    """Reflection points (..., 3) on the ball, probe frame, metres (the ball centre is 0)."""
    _check_distance(distance_over_radius)
    x, y = _float(x), _float(y)
    _, n = _view_and_normal(x.astype(np.float64), y.astype(np.float64), distance_over_radius)
    return (n * radius_m).astype(np.result_type(x, y), copy=False)
