"""The analytic room of the furniture-growth tests: a 6 x 3 x 6 m box, capture positions in front
of a cabinet and above its top, exact ray-box depths (shared by test_furniture_depth.py and
test_furniture_tops.py)."""
from __future__ import annotations

import numpy as np

from usdibl.spatial.geom.carving import SightRays, fibonacci_dirs

LO, HI, TOL = np.array([-3.0, 0.0, -3.0]), np.array([3.0, 3.0, 3.0]), 0.05
STEP = 3 * TOL


def views() -> np.ndarray:
    """The nine capture positions, 1.4 m high, in front of the cabinet (x 0 .. 1.6)."""
    x, z = np.meshgrid([0.0, 0.8, 1.6], [-1.0, 0.0, 1.0], indexing="ij")
    return np.stack([x.ravel(), np.full(x.size, 1.4), z.ravel()], axis=1)


def box_depth(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance along each ray to the box lo..hi (inf where it misses or lies behind)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
        tn = np.nanmax(np.minimum(t0, t1), axis=1)
        tf = np.nanmin(np.maximum(t0, t1), axis=1)
    return np.where((tf >= tn) & (tn > 0), tn, np.inf)


def room_exit(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance along each ray (from inside) to the room's walls."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.nanmin(np.maximum((LO - o) / d, (HI - o) / d), axis=1)


def sight_rays(cab_lo: np.ndarray, cab_hi: np.ndarray, glance_deg: float | None = None) -> SightRays:
    """Every lattice direction from every view and the depth of its first surface (cabinet or
    room); with ``glance_deg``, a ray meeting the cabinet's top at less than that angle is given
    the surface beyond it (a glancing top's photo-consistency spreads along the ray)."""
    dirs = fibonacci_dirs(4096)
    o_all, d_all, t_all = [], [], []
    for v in views():
        o = np.broadcast_to(v, dirs.shape)
        exit_room = room_exit(o, dirs)
        t_box = box_depth(o, dirs, cab_lo, cab_hi)
        if glance_deg is not None:
            hit_y = o[:, 1] + np.where(np.isfinite(t_box), t_box, 0.0) * dirs[:, 1]
            glancing = np.isfinite(t_box) & (np.abs(hit_y - cab_hi[1]) < 1e-6) & (
                -dirs[:, 1] < np.sin(np.radians(glance_deg)))
            t_box = np.where(glancing, np.inf, t_box)
        o_all.append(o)
        d_all.append(dirs)
        t_all.append(np.minimum(t_box, exit_room))
    return SightRays(np.concatenate(o_all), np.concatenate(d_all), np.concatenate(t_all))
