"""A fit as an :class:`~usdibl.spatial.light.AreaLight` (the end of steps 5 to 7)."""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..light import AreaLight
from .regions import Candidate
from .vectors import normalised

__all__ = ["make_light"]


def make_light(shape: str, centre: NDArray, n: NDArray, ex: NDArray, ey: NDArray, w: float, hgt: float,
               radius: float, texture: NDArray, cand: Candidate, sample_count: int, share: float,
               residuals: Mapping[str, float], flags: Sequence[str]) -> AreaLight:
    """The extracted light of a fit: frame (x, y, -n, centre), size, texture and its mean, the
    region's facts (``custom["seed_provenance"]``: how its seed was found; flag ``ray-seed`` for a
    ray-convergence seed, :mod:`.ray_seeds`)."""
    tex = np.ascontiguousarray(texture, dtype=np.float32)
    radiance = tex.reshape(-1, 3).astype(np.float64).mean(axis=0)
    m = np.eye(4)
    m[:3, 0] = normalised(ex)
    m[:3, 1] = normalised(ey)
    m[:3, 2] = -normalised(n)
    m[:3, 3] = np.asarray(centre, np.float64)
    if cand.seed_how.startswith("ray convergence"):
        flags = [*flags, "ray-seed"]
    return AreaLight(shape=shape, world_from_light=m, width=float(w), height=float(hgt), radius=float(radius),
                     radiance=radiance, texture=tex, provenance="extracted",
                     seed=np.asarray(cand.seed_world, np.float64), threshold=float(cand.thr),
                     eigenvalues=np.asarray(cand.eigenvalues, np.float64), cone_axis=cand.axes[0].copy(),
                     sample_count=int(sample_count), energy_share=float(share),
                     fit_residual=float(residuals.get(shape, 0.0)),
                     residuals={k: float(v) for k, v in residuals.items()}, flags=tuple(dict.fromkeys(flags)),
                     merged_seeds=(), region_voxels=int(cand.loc.shape[0]),
                     custom={"seed_provenance": cand.seed_how} if cand.seed_how else {})
