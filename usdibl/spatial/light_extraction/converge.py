"""Do a light's rays converge on it? Local lights against the sun and the sky (ray convergence).

The rays of a local light at distance D from the capture positions converge on it: a ray's
direction turns with its origin, ``d_i - mean(d) ~ -(o_i - mean(o))_perp / D``. The rays of a
distant source seen through an opening (the sun, a bright sky) are parallel: their directions do
not depend on where they were captured. :func:`convergence` regresses the direction offsets on
the origin offsets (perpendicular to the mean direction); ``k = 1 / D_convergence``, and
``k x distance`` (the fitted light's distance from the mean origin) is about 1 for a light whose
rays meet where it was fitted and about 0 for a parallel bundle.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["convergence", "MIN_CONVERGENCE", "MIN_VIEW_SPREAD_M"]

#: A light's rays converge when k x distance is at least this (0.15: they meet within about 7 x
#: the fitted distance). A parallel bundle gives about 0; the family's lamps 0.35 - 1 (a large or
#: near panel lowers it: its rays' directions spread over the panel as well as with the origin).
MIN_CONVERGENCE = 0.15

#: The regression needs origins spread at least this far (RMS, perpendicular to the bundle,
#: metres; 5 cm: one capture position's rays say nothing about convergence).
MIN_VIEW_SPREAD_M = 0.05


def convergence(o: NDArray, d: NDArray, centre: NDArray) -> dict[str, Any]:
    """How the rays (o, d) converge: ``ratio`` = k x distance (None: one view), ``distance_m``
    (of the fitted centre from the mean origin), ``convergence_m`` (1 / k; inf when k <= 0),
    ``view_spread_m``, ``converges`` (ratio >= :data:`MIN_CONVERGENCE`, or undetermined)."""
    o = np.asarray(o, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    dm = d.mean(axis=0)
    dm /= max(float(np.linalg.norm(dm)), 1e-12)
    u = o - o.mean(axis=0)
    u -= np.outer(u @ dm, dm)
    v = d - d.mean(axis=0)
    uu = float(np.sum(u * u))
    spread = float(np.sqrt(uu / max(len(o), 1)))
    dist = float(np.linalg.norm(np.asarray(centre, dtype=np.float64) - o.mean(axis=0)))
    if spread < MIN_VIEW_SPREAD_M or len(o) < 3:
        return {"ratio": None, "distance_m": dist, "convergence_m": None, "view_spread_m": spread,
                "converges": True}
    k = -float(np.sum(u * v)) / uu
    ratio = k * dist
    return {"ratio": ratio, "distance_m": dist, "convergence_m": (1.0 / k) if k > 0 else float("inf"),
            "view_spread_m": spread, "converges": bool(ratio >= MIN_CONVERGENCE)}
