"""Steps 5 to 7 without radiance samples: plane, shape and texture from the focal volume alone.

The plane maximises the squared luminance gradient of the volume sampled on it (Tenengrad),
from the PCA axes and directions of a hemisphere; the extent comes from the volume's
cross-section on it; the texture is the volume's mean radiance at texel centres. A sphere is
the bright voxels' volume at their centroid.

References
----------
Tenenbaum, J. M. (1970). Accommodation in computer vision. PhD thesis, Stanford.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..light import AreaLight
from .crop import Crop
from .make import make_light
from .plane import (WINDOW_ATTEMPTS, WINDOW_GROWTH, WINDOW_REACH, fibonacci_hemisphere, optimise_plane, tenengrad,
                    window_radius)
from .regions import Candidate
from .settings import LightSettings
from .shape import choose_shape, fit_to_world, planar_fits
from .texture import disk_rgb_from_volume, region_field, texture_from_volume
from .vectors import outline, perp_frame, sphere_frame

__all__ = ["sphere_from_volume", "planar_from_volume", "SPHERE_OF_VOXEL"]

#: Radius of a sphere of one voxel's volume, in voxels: (3 / (4 pi))^(1/3) (a sphere of n
#: voxels has radius SPHERE_OF_VOXEL n^(1/3) h).
SPHERE_OF_VOXEL = (3.0 / (4.0 * math.pi)) ** (1.0 / 3.0)

#: The sphere's residual counts the voxels within this many radii (and at least as many
#: voxels) of its centre: twice the radius sees the whole bright blob and its dark surround.
SPHERE_RESIDUAL_REACH = 2

#: Hemisphere directions tried as plane normals besides the PCA axes (32: about 20 degrees
#: apart, within reach of Nelder-Mead's first tilt).
HEMISPHERE_STARTS = 32

#: Sampling step of the Tenengrad patch, voxels (half a voxel: the trilinear field's gradient
#: is resolved).
TENENGRAD_STEP_VOXELS = 0.5

#: Sampling step of the cross-section the extent is fitted to, voxels (a quarter voxel).
CROSS_SECTION_STEP_VOXELS = 0.25


def sphere_from_volume(crop: Crop, cand: Candidate, settings: LightSettings, flags: list[str]
                       ) -> AreaLight:
    """Sphere of the bright voxels' volume at their centroid; residual on the voxels of a ball of
    twice the radius."""
    h = crop.h
    loc = cand.loc
    yv = crop.y[tuple(loc.T)].astype(np.float64)
    bright = yv >= settings.bright_relative * cand.seed_y
    pts = crop.world(loc)
    c = (pts[bright] * yv[bright, None]).sum(axis=0) / yv[bright].sum()
    r = SPHERE_OF_VOXEL * h * float(np.count_nonzero(bright)) ** (1.0 / 3.0)
    reach = max(SPHERE_RESIDUAL_REACH * r, SPHERE_RESIDUAL_REACH * h)
    span = int(math.ceil(reach / h)) + 1
    ci = np.floor(crop.to_index(c) + 0.5).astype(np.int64)
    lo = np.maximum(ci - span, 0)
    hi = np.minimum(ci + span, np.asarray(crop.shape) - 1)
    sub = np.stack(np.meshgrid(*[np.arange(lo[a], hi[a] + 1) for a in range(3)], indexing="ij"), -1).reshape(-1, 3)
    field_ = region_field(crop, cand, crop.y)
    wp = crop.world(sub)
    near = np.linalg.norm(wp - c, axis=1) <= reach
    sub, wp = sub[near], wp[near]
    obs = field_[tuple(sub.T)] >= settings.bright_relative * cand.seed_y
    pred = np.linalg.norm(wp - c, axis=1) <= r
    nb = max(int(obs.sum()), 1)
    residual = float(np.count_nonzero(obs != pred)) / nb
    rgb = np.stack([crop.rgb[k][tuple(loc[bright].T)] for k in range(3)], axis=-1).mean(axis=0)
    if crop.near_border(c[None] + r * np.vstack([np.eye(3), -np.eye(3)])):
        flags = flags + ["border"]
    n, ex, ey = sphere_frame()
    return make_light("sphere", c, n, ex, ey, 2 * r, 2 * r, r, rgb.reshape(1, 1, 3), cand, 0, 0.0,
                      {"sphere": residual}, flags)


def _cross_section(crop: Crop, field_: NDArray, p0: NDArray, u: NDArray, v: NDArray, radius: float,
                   bright_thr: float) -> tuple[NDArray, NDArray]:
    """In-plane points of the window (a quarter-voxel grid) and whether the volume is bright there."""
    step = CROSS_SECTION_STEP_VOXELS * crop.h
    f = np.arange(-radius + 0.5 * step, radius, step)
    aa, bb = np.meshgrid(f, f, indexing="ij")
    ab = np.stack([aa.ravel(), bb.ravel()], axis=1)
    inwin = (ab ** 2).sum(axis=1) < radius * radius
    ab = ab[inwin]
    pts = p0 + ab[:, :1] * u + ab[:, 1:] * v
    return ab, crop.sample(field_, pts) >= bright_thr


def planar_from_volume(crop: Crop, cand: Candidate, settings: LightSettings, flags: list[str]
                       ) -> AreaLight | str:
    """Plane by the Tenengrad focus measure, extent from the cross-section of the volume on it.

    The search window grows by ``WINDOW_GROWTH`` while the bright cross-section reaches its
    rim, at most ``WINDOW_ATTEMPTS`` times (then the light is flagged ``window-limited``).
    """
    h = crop.h
    field_ = region_field(crop, cand, crop.y)
    c0 = cand.core_centroid
    radius = window_radius(cand, h)
    starts = list(cand.core_axes[::-1]) + list(cand.axes[::-1]) + list(fibonacci_hemisphere(HEMISPHERE_STARTS))

    def cost(p0: NDArray, n: NDArray, u: NDArray, v: NDArray) -> float:
        return -tenengrad(crop, field_, p0, u, v, radius, TENENGRAD_STEP_VOXELS * h)

    for attempt in range(WINDOW_ATTEMPTS):
        p0, n, _ = optimise_plane(cost, starts, c0, radius, h)
        # emit towards where the rays come from (the count-weighted centroid of the volume)
        if float(np.dot(crop.ray_centroid - p0, n)) < 0:
            n = -n
        u, v = perp_frame(n)
        ab, bright = _cross_section(crop, field_, p0, u, v, radius, settings.bright_relative * cand.seed_y)
        if not bright.any():
            return "no bright cross-section on the fitted plane"
        fits = planar_fits(ab, bright, settings)
        if not fits:
            return "no planar shape could be fitted to the cross-section"
        best = choose_shape(fits, {k: f_.errors / int(bright.sum()) for k, f_ in fits.items()})
        fit = fits[best]
        reach = float(np.max(np.linalg.norm(ab[bright], axis=1)))
        if reach < WINDOW_REACH * radius or attempt == WINDOW_ATTEMPTS - 1:
            if reach >= WINDOW_REACH * radius:
                flags = flags + ["window-limited"]
            break
        radius *= WINDOW_GROWTH
    residuals = {k: f_.errors / int(bright.sum()) for k, f_ in fits.items()}
    centre, ex, ey, w, hgt = fit_to_world(fit, p0, u, v, n)
    if fit.shape == "rect":
        tex = texture_from_volume(crop, cand, centre, ex, ey, w, hgt, settings)
    else:
        tex = disk_rgb_from_volume(crop, cand, centre, ex, ey, fit.radius).reshape(1, 1, 3)
    if crop.near_border(outline(fit.shape, centre, ex, ey, w, hgt, fit.radius)):
        flags = flags + ["border"]
    return make_light(fit.shape, centre, n, ex, ey, w, hgt, fit.radius, tex, cand, 0, 0.0, residuals, flags)
