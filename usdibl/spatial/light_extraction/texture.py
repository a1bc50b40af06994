"""Step 7, texture and radiance: the light's radiance texture from the rays or the volume.

Textures are float32 in the UsdLux RectLight orientation (row 0 at local +Y, column 0 at local
+X: seen from the lit side the image reads upright and unmirrored). From the rays: the samples
whose pixel footprint lies wholly inside the rectangle, binned at about
``texture_samples_per_texel`` per texel, robust to mis-tracked rays; from the volume: its mean
radiance at texel centres.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from .crop import Crop
from .rays import RaySet
from .regions import Candidate
from .settings import LightSettings

__all__ = ["texel_to_light_local", "local_to_texel", "region_field", "texture_from_rays", "group_median",
           "neighbourhood_median", "texture_from_volume", "disk_rgb_from_volume", "FOOTPRINT_MIN_COS",
           "MIN_INTERIOR_SAMPLES"]

#: Floor of |cos| when a pixel footprint is stretched onto the light's plane (0.1: a grazing
#: ray's footprint is taken at most 10 times its width, not unbounded).
FOOTPRINT_MIN_COS = 0.1

#: Fewest samples wholly inside the light for the texture to use only those (fewer: all the
#: samples that hit it, edge pixels included).
MIN_INTERIOR_SAMPLES = 4

#: A sample more than this share off the median of its texel's 3 x 3 neighbourhood is dropped
#: (15 %: rays of a mis-tracked probe that graze an edge; sensor noise is far smaller).
TEXEL_OUTLIER_SHARE = 0.15

#: Samples per side of the square grid averaged for a disk's radiance from the volume (9).
DISK_RGB_GRID = 9


def texel_to_light_local(row: ArrayLike, col: ArrayLike, tex_height: int, tex_width: int, width: float,
                         height: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Light-local (x, y) of texel centres of a RectLight texture (UsdLux orientation).

    The texture's first pixel of the top row (row 0, column 0) is at local (+X, +Y), the last
    pixel of the bottom row at (-X, -Y) (UsdLux: texture min coordinates at (+X, +Y), max at
    (-X, -Y)): x = (0.5 - (col + 0.5) / W) width, y = (0.5 - (row + 0.5) / H) height.
    """
    r = np.asarray(row, dtype=np.float64)
    c = np.asarray(col, dtype=np.float64)
    return (0.5 - (c + 0.5) / tex_width) * width, (0.5 - (r + 0.5) / tex_height) * height


def local_to_texel(x: NDArray, y: NDArray, tex_height: int, tex_width: int, width: float, height: float
                   ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(row, column) of the texel holding light-local (x, y), clipped to the texture."""
    col = np.floor((0.5 - x / width) * tex_width).astype(np.int64)
    row = np.floor((0.5 - y / height) * tex_height).astype(np.int64)
    return np.clip(row, 0, tex_height - 1), np.clip(col, 0, tex_width - 1)


def region_field(crop: Crop, cand: Candidate, values: NDArray) -> NDArray:
    """A crop field with the voxels of other regions zeroed (what this light may explain)."""
    other = (crop.claimed != 0) & (crop.claimed != cand.region_id)
    return np.where(other, 0.0, values).astype(np.float32)


def texture_from_rays(rays: RaySet, sel: NDArray, t: NDArray, lx: NDArray, ly: NDArray, cos: NDArray,
                       foot_rad: NDArray, width: float, height: float, settings: LightSettings) -> NDArray:
    """Bin the samples whose pixel footprint (half-diagonal ``foot_rad`` radians at distance t,
    stretched by 1 / |cos| on the plane) lies wholly inside the rectangle into a texture in the
    UsdLux orientation; empty texels take the nearest filled texel's value."""
    foot = t * foot_rad / np.maximum(np.abs(cos), FOOTPRINT_MIN_COS)
    inside = (np.abs(lx) <= 0.5 * width - foot) & (np.abs(ly) <= 0.5 * height - foot)
    if np.count_nonzero(inside) < MIN_INTERIOR_SAMPLES:
        inside = np.ones(sel.size, dtype=bool)
    n = int(np.count_nonzero(inside))
    if n == 0:
        return np.zeros((1, 1, 3), np.float32)
    per = max(1.0, n / settings.texture_samples_per_texel)
    aspect = max(width, 1e-9) / max(height, 1e-9)
    tw = int(np.clip(round(math.sqrt(per * aspect)), 1, settings.texture_max_res))
    th = int(np.clip(round(math.sqrt(per / aspect)), 1, settings.texture_max_res))
    row, col = local_to_texel(lx[inside], ly[inside], th, tw, width, height)
    k = row * tw + col
    rgb = rays.rgb[sel[inside]]
    # robust texel mean: drop samples more than 15 % off the median of the texel and its eight
    # neighbours (rays of a mis-tracked probe that graze an edge; sensor noise is far smaller)
    y = rays.y[sel[inside]]
    ref = neighbourhood_median(group_median(k, y, th * tw).reshape(th, tw)).reshape(-1)[k]
    keep = (np.abs(y - ref) <= TEXEL_OUTLIER_SHARE * np.abs(ref)) | ~np.isfinite(ref)
    if not keep.any():          # no texel has a majority (a few scattered rays): keep them all
        keep[:] = True
    k, rgb = k[keep], rgb[keep]
    cnt = np.bincount(k, minlength=th * tw).reshape(th, tw)
    img = np.stack([np.bincount(k, rgb[:, c], minlength=th * tw) for c in range(3)],
                   axis=-1).reshape(th, tw, 3).astype(np.float64)
    filled = cnt > 0
    img[filled] /= cnt[filled, None]
    if not filled.all():
        _, (ri, ci) = ndimage.distance_transform_edt(~filled, return_indices=True)
        img = img[ri, ci]
    return img.astype(np.float32)


def group_median(k: NDArray, y: NDArray, groups: int) -> NDArray:
    """Median of y per group label k in [0, groups) (NaN for empty groups)."""
    out = np.full(groups, np.nan)
    if k.size == 0:
        return out
    order = np.lexsort((y, k))
    ks, ys = k[order], y[order]
    start = np.searchsorted(ks, np.arange(groups), side="left")
    stop = np.searchsorted(ks, np.arange(groups), side="right")
    n = stop - start
    ok = n > 0
    lo = start[ok] + (n[ok] - 1) // 2
    hi = start[ok] + n[ok] // 2
    out[ok] = 0.5 * (ys[lo] + ys[hi])
    return out


def neighbourhood_median(img: NDArray) -> NDArray:
    """Median of each pixel's 3 x 3 neighbourhood, ignoring NaN (NaN where all are NaN)."""
    pad = np.pad(img, 1, mode="constant", constant_values=np.nan)
    h, w = img.shape
    stack = np.stack([pad[i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=0)
    out = np.full(img.shape, np.nan)
    ok = np.isfinite(stack).any(axis=0)
    if ok.any():
        out[ok] = np.nanmedian(stack[:, ok], axis=0)
    return out


def texture_from_volume(crop: Crop, cand: Candidate, centre: NDArray, ex: NDArray, ey: NDArray, width: float,
                         height: float, settings: LightSettings) -> NDArray:
    """The volume's mean radiance at texel centres (UsdLux orientation), one texel per voxel.

    Texel centres nearer than half a voxel to an edge are moved inwards by half a voxel, so the
    trilinear lookup does not mix in the dark surround."""
    h = crop.h
    tw = int(np.clip(round(width / h), 1, settings.texture_max_res))
    th = int(np.clip(round(height / h), 1, settings.texture_max_res))
    rr, cc = np.meshgrid(np.arange(th), np.arange(tw), indexing="ij")
    x, y = texel_to_light_local(rr, cc, th, tw, width, height)
    lim_x = max(0.5 * width - 0.5 * h, 0.0)
    lim_y = max(0.5 * height - 0.5 * h, 0.0)
    x, y = np.clip(x, -lim_x, lim_x), np.clip(y, -lim_y, lim_y)
    pts = centre + x[..., None] * ex + y[..., None] * ey
    return np.stack([crop.sample(region_field(crop, cand, crop.rgb[k]), pts) for k in range(3)], axis=-1)


def disk_rgb_from_volume(crop: Crop, cand: Candidate, centre: NDArray, ex: NDArray, ey: NDArray,
                         radius: float) -> NDArray:
    """Mean RGB of the volume over a disk (half a voxel inside its rim), on a square grid."""
    r = max(radius - 0.5 * crop.h, 0.0)
    f = np.linspace(-r, r, DISK_RGB_GRID)
    aa, bb = np.meshgrid(f, f, indexing="ij")
    keep = aa ** 2 + bb ** 2 <= r * r + 1e-12
    pts = centre + aa[keep][:, None] * ex + bb[keep][:, None] * ey
    return np.stack([crop.sample(region_field(crop, cand, crop.rgb[k]), pts) for k in range(3)], -1).mean(axis=0)

