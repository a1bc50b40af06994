"""Photo-consistency of a box face: the face swept along its normal through the focal volume.

:func:`photo_sweep` is the depth-from-focus check the room faces and the furniture boxes share
(moved here from :mod:`.fit` unchanged so that :mod:`.fit` and :mod:`.furniture` both use it
without an import cycle): a face is *confirmed* where the sweep has a clear minimum and *moved*
to it (:func:`accept_shift`) when the minimum is sharp and at least a voxel away.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from numpy.typing import NDArray

from ..focal.sampling import sample_volume
from .meshes import FACE_DIRS, face_rect

__all__ = ["photo_sweep", "accept_shift", "confirmed", "CONFIRM_CONTRAST", "MOVE_CONTRAST", "SWEEP_SPAN_VOXELS"]

#: A face is confirmed when the sweep's edges are this much less consistent than its minimum...
CONFIRM_CONTRAST = 1.5
#: ...and moved only to a minimum this sharp.
MOVE_CONTRAST = 2.0
#: Half-width of the sweep, voxels (depth from focus resolves about a voxel; +-3 brackets it).
SWEEP_SPAN_VOXELS = 3.0
#: Sweep step, voxels.
SWEEP_STEP_VOXELS = 0.25
#: Fewest samples crossing a voxel for its variance to count in a face's score.
SWEEP_MIN_COUNT = 6
#: Face sample spacing: a voxel, but no finer than this, metres...
SWEEP_MIN_SPACING = 0.02
#: ...with 3 to 60 samples along each face edge (a 60 x 60 grid is plenty for a mean).
SWEEP_SAMPLES = (3, 60)
#: Face samples stay this far inside the face's edges, metres (corners meet other surfaces)...
SWEEP_INSET = 0.15
#: ...or this share of its shorter edge on small faces.
SWEEP_INSET_FRACTION = 0.2
#: A sweep is judged only when at least this share of the face's samples is seen at offset 0.
SWEEP_MIN_SUPPORT = 0.2
#: Smallest score a contrast is divided by (a perfectly consistent face).
_SCORE_EPS = 1e-12
#: Slack that keeps the sweep's last offset (+span) in the range despite float rounding, voxels.
_RANGE_EPS = 1e-9
#: A face's offset counts as moved by at least a voxel within this, metres (float rounding).
_VOXEL_EPS = 1e-12


def photo_sweep(volume, r: NDArray, lo: NDArray, hi: NDArray, face: str, inward: bool, *,
                span_voxels: float = SWEEP_SPAN_VOXELS, min_count: int = SWEEP_MIN_COUNT,
                threads: int | None = None) -> dict[str, float]:
    """Sweep one face along its axis through the focal volume; the offset of least variance.

    Returns ``{"shift": metres along the room axis (signed), "score0", "score", "contrast",
    "support"}`` where score is the count-weighted mean log-luminance variance over the face,
    contrast the sweep's worse edge over its minimum and support the share of the face seen.
    """
    h = volume.grid.voxel_size
    axis, sign = FACE_DIRS[face]
    o, u, v = face_rect(lo, hi, axis, sign, inward)
    lu, lv = np.linalg.norm(u), np.linalg.norm(v)
    nu = int(np.clip(lu / max(h, SWEEP_MIN_SPACING), *SWEEP_SAMPLES))
    nv = int(np.clip(lv / max(h, SWEEP_MIN_SPACING), *SWEEP_SAMPLES))
    inset = min(SWEEP_INSET, SWEEP_INSET_FRACTION * min(lu, lv))
    s = np.linspace(inset / lu, 1 - inset / lu, nu) if lu > 2 * inset else np.array([0.5])
    t = np.linspace(inset / lv, 1 - inset / lv, nv) if lv > 2 * inset else np.array([0.5])
    base = (o + s[None, :, None] * u + t[:, None, None] * v).reshape(-1, 3)
    shifts = np.arange(-span_voxels, span_voxels + _RANGE_EPS, SWEEP_STEP_VOXELS) * h
    e = np.zeros(3)
    e[axis] = 1.0
    pts = base[None, :, :] + shifts[:, None, None] * e
    world = pts.reshape(-1, 3) @ r.T
    var = sample_volume(volume, world, field="log_luminance_variance", fill=0.0, threads=threads).reshape(pts.shape[:2])
    cnt = sample_volume(volume, world, field="count", fill=0.0, threads=threads).reshape(pts.shape[:2])
    w = (cnt >= min_count).astype(np.float64)
    denom = w.sum(axis=1)
    score = np.where(denom > 0, (var * w).sum(axis=1) / np.maximum(denom, 1), np.inf)
    k0 = int(np.argmin(np.abs(shifts)))
    if not np.isfinite(score).any() or denom[k0] < SWEEP_MIN_SUPPORT * len(base):
        return {"shift": 0.0, "score0": float("nan"), "score": float("nan"), "contrast": float("nan"),
                "support": float(denom[k0] / max(len(base), 1))}
    k = int(np.argmin(score))
    edge = max(score[0], score[-1])
    return {"shift": float(shifts[k]) if 0 < k < len(shifts) - 1 else 0.0, "score0": float(score[k0]),
            "score": float(score[k] if 0 < k < len(shifts) - 1 else score[k0]),
            "contrast": float(edge / max(score[k], _SCORE_EPS)), "support": float(denom[k0] / len(base))}


def accept_shift(res: Mapping[str, float], voxel: float) -> bool:
    """Move a face only to a sharp photo-consistency minimum at least a voxel away.

    Smaller corrections are below what a voxel-sized synthetic aperture resolves: the
    least-squares plane through thousands of points is the better estimate there.
    """
    return bool(res.get("shift") and math.isfinite(res.get("contrast", float("nan")))
                and res["contrast"] >= MOVE_CONTRAST and abs(res["shift"]) >= voxel - _VOXEL_EPS)


def confirmed(res: Mapping[str, float]) -> bool:
    """A face is confirmed when its sweep's edges are :data:`CONFIRM_CONTRAST` times less consistent than its minimum."""
    return bool(math.isfinite(res["contrast"]) and res["contrast"] >= CONFIRM_CONTRAST)
