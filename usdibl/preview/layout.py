"""Tiles and contact sheets: pure functions on display images (``(H, W, 3)`` floats in [0, 1])."""
from __future__ import annotations

import numpy as np

__all__ = ["fit", "row", "stack", "focal_slice", "PAD", "BACKGROUND"]

#: Pixels between tiles and around a sheet.
PAD = 4
#: Sheet background (display value): a dark grey, so black texels stay visible as black.
BACKGROUND = 0.12


def fit(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """``image`` scaled (keeping its aspect) to fit ``width`` x ``height``: box-averaged when
    shrinking (every source pixel counts: a one-texel sun is not dropped), nearest when growing."""
    img = np.asarray(image, np.float32)
    h, w = img.shape[:2]
    s = min(width / w, height / h)
    nw, nh = max(1, int(round(w * s))), max(1, int(round(h * s)))
    ys = np.minimum((np.arange(nh + 1) * h / nh).astype(int), h)
    xs = np.minimum((np.arange(nw + 1) * w / nw).astype(int), w)
    if nh <= h and nw <= w:  # box average by band sums: no full-size copy (a 16k dome is 1.5 GiB)
        bands = np.add.reduceat(img, ys[:-1], axis=0).astype(np.float64)  # float32 sums of a few rows
        blocks = np.add.reduceat(bands, xs[:-1], axis=1)
        area = (np.diff(ys)[:, None] * np.diff(xs)[None, :])[..., None]
        return (blocks / area).astype(np.float32)
    yi = np.minimum((np.arange(nh) + 0.5) * h / nh, h - 1).astype(int)
    xi = np.minimum((np.arange(nw) + 0.5) * w / nw, w - 1).astype(int)
    return img[yi][:, xi]


def row(tiles: list[np.ndarray], height: int, pad: int = PAD) -> np.ndarray:
    """Tiles side by side at one ``height`` (each keeps its aspect), ``pad`` apart."""
    scaled = [fit(t, 10 ** 6, height) for t in tiles]
    width = sum(t.shape[1] for t in scaled) + pad * (len(scaled) + 1)
    out = np.full((height + 2 * pad, max(width, 1), 3), BACKGROUND, np.float32)
    x = pad
    for t in scaled:
        out[pad:pad + t.shape[0], x:x + t.shape[1]] = t[..., :3]
        x += t.shape[1] + pad
    return out


def stack(rows: list[np.ndarray]) -> np.ndarray:
    """Rows one below the other, left-aligned, on the background."""
    rows = [r for r in rows if r.size]
    if not rows:
        return np.full((1, 1, 3), BACKGROUND, np.float32)
    width = max(r.shape[1] for r in rows)
    out = np.full((sum(r.shape[0] for r in rows), width, 3), BACKGROUND, np.float32)
    y = 0
    for r in rows:
        out[y:y + r.shape[0], :r.shape[1]] = r
        y += r.shape[0]
    return out


def focal_slice(ijk: np.ndarray, mean: np.ndarray, dims: tuple[int, int, int], up: int = 1,
                weights: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """The horizontal slice of a sparse focal volume through its brightest voxel.

    Parameters
    ----------
    ijk : (M, 3) int
        Voxel indices of the stored voxels.
    mean : (M, 3) float
        Their mean radiance.
    dims : (3,) int
        Grid dimensions.
    up : int
        The grid axis that is up (1 for a Y-up stage, 2 for Z-up).
    weights : (3,) float, optional
        Luminance weights (default Rec.709).

    Returns
    -------
    image : (A, B, 3) float32
        Mean radiance on the slice (0 where no voxel is stored), rows along the first of the
        two other axes.
    level : int
        The slice's index along ``up``.
    """
    w = np.array([0.2126, 0.7152, 0.0722]) if weights is None else np.asarray(weights, float)
    ijk = np.asarray(ijk, np.int64).reshape(-1, 3)
    mean = np.asarray(mean, np.float32).reshape(-1, 3)
    a, b = [k for k in range(3) if k != up]
    img = np.zeros((int(dims[a]), int(dims[b]), 3), np.float32)
    if not len(ijk):
        return img, 0
    lum = np.where(np.isfinite(mean @ w), mean @ w, -np.inf)
    level = int(ijk[int(np.argmax(lum)), up])
    on = ijk[:, up] == level
    img[ijk[on, a], ijk[on, b]] = mean[on]
    return img, level
