"""The mirror-ball pixels the spatial stage reads (shared by the probe and light-extraction tests)."""
from __future__ import annotations

import math

import numpy as np

from usdibl.probe.mirrorball import mirrorball_to_world, pixel_to_disc
from usdibl.probe.resample import DEFAULT_MASK_POLAR_DEG
from usdibl.spatial.radiance_samples import RIM_INSET_PX


def family_ball(res: int) -> tuple[float, tuple[float, float]]:
    """Radius and centre (pixels) of the family's ball in a ``res`` x ``res`` frame (usdibl_samples.captures)."""
    return 0.46875 * res, (0.5 * res, 0.5 * res)


def stage_pixels(res: int):
    """Disc coordinates, rows, cols and world directions of the pixels radiance_samples reads
    (inside the rim inset, within the default mask's polar angle)."""
    radius, centre = family_ball(res)
    rr, cc = np.mgrid[0:res, 0:res]
    x, y = pixel_to_disc(cc, rr, centre, radius)
    lim = 1.0 - RIM_INSET_PX / radius
    k = x * x + y * y <= lim * lim
    d = mirrorball_to_world(x[k], y[k])
    keep = d[:, 2] >= math.cos(math.radians(DEFAULT_MASK_POLAR_DEG))
    return x[k][keep], y[k][keep], rr[k][keep], cc[k][keep], d[keep]
