"""Ball or facing disk by the views' outlines.

Seen from one side a ball and a disk facing the viewer cast the same bright rays; the two
residuals (:func:`usdibl.spatial.light_extraction.shape.shape_fits`) differ by the rays of their
edge pixels only. The geometry of the views separates them: a ball of radius r subtends the same
solid angle pi r^2 / D^2 from every capture position at distance D, a disk of normal n subtends
pi r^2 cos(theta) / D^2, theta the angle between n and the view. Per capture position k the
bright rays through the light give its solid angle Omega_k; with a_k = log(Omega_k D_k^2) and
c_k = log cos(theta_k), a ball has a_k constant, a disk a_k = const + c_k: the slope of a_k on
c_k is 0 for a ball and 1 for a disk, whatever the pixels (a pixel half covered is bright or not
at the half level; the sum over a view does not depend on which).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .rays import RaySet, line_distance

__all__ = ["OUTLINE_REACH", "OUTLINE_MIN_PX", "OUTLINE_SPLIT", "OUTLINE_SURE", "LEVEL_DEG", "ball_or_disk", "off_axis_deg", "outline_slope"]

#: The bright rays that count for a view pass within OUTLINE_REACH x the light's radius of its
#: centre (1.5: a ball's rays lie within r, an oblique disk's within r too; further out, another
#: lamp's stray bright rays in the window).
OUTLINE_REACH = 1.5

#: A capture position counts when it sees the light in at least OUTLINE_MIN_PX bright pixels
#: (8: below, one pixel's edge is an eighth of the area and the log area is noise).
OUTLINE_MIN_PX = 8

#: Fewest counted positions for a slope (3: a line through two points has no residual).
OUTLINE_MIN_VIEWS = 3

#: Smallest cos(theta) a view enters with (0.05, 87 degrees: a disk seen edge-on has no area).
OUTLINE_MIN_COS = 0.05


def _views(rays: RaySet, bright: NDArray, groups: NDArray, centre: NDArray, radius: float
           ) -> tuple[NDArray, NDArray, NDArray]:
    """Per capture position with enough bright pixels: solid angle, origin, pixel count."""
    near = bright & (line_distance(rays, centre) <= OUTLINE_REACH * radius)
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    _, inv = np.unique(np.asarray(groups)[idx], return_inverse=True)
    inv = inv.ravel()
    k = int(inv.max()) + 1
    cnt = np.bincount(inv, minlength=k).astype(np.float64)
    omega = np.bincount(inv, weights=rays.sa[idx], minlength=k)
    o = np.stack([np.bincount(inv, weights=rays.o[idx, c], minlength=k) for c in range(3)], axis=1) / cnt[:, None]
    keep = cnt >= OUTLINE_MIN_PX
    return omega[keep], o[keep], cnt[keep]


def outline_slope(rays: RaySet, bright: NDArray, groups: NDArray, centre: NDArray, normal: NDArray,
                  radius: float) -> dict[str, float] | None:
    """How each view's solid angle of the light follows the cosine of its obliquity: the slope of
    log(Omega D^2) on log cos(theta) over the capture positions (0: a ball, 1: a disk of normal
    ``normal``), its standard error, the spread (standard deviation) of log cos(theta) and the
    number of positions. None with fewer than :data:`OUTLINE_MIN_VIEWS` positions or no spread."""
    omega, o, cnt = _views(rays, bright, groups, np.asarray(centre, np.float64), float(radius))
    if omega.size < OUTLINE_MIN_VIEWS:
        return None
    to = o - np.asarray(centre, np.float64)
    dist = np.linalg.norm(to, axis=1)
    cos = np.abs(to @ np.asarray(normal, np.float64)) / np.maximum(dist, 1e-12)
    c = np.log(np.maximum(cos, OUTLINE_MIN_COS))
    a = np.log(np.maximum(omega, 1e-300) * dist * dist)
    w = cnt / cnt.sum()                       # a view of more pixels measures its area better
    cm, am = float(w @ c), float(w @ a)
    var_c = float(w @ (c - cm) ** 2)
    if var_c <= 0.0:
        return None
    slope = float(w @ ((c - cm) * (a - am))) / var_c
    resid = a - am - slope * (c - cm)
    dof = max(omega.size - 2, 1)
    sigma2 = float(w @ resid ** 2) * omega.size / dof
    se = math.sqrt(sigma2 * float((w * w) @ (c - cm) ** 2)) / var_c
    return {"slope": slope, "slope_se": se, "spread": math.sqrt(var_c), "views": int(omega.size),
            "scatter": math.sqrt(float(w @ resid ** 2))}


#: The slope halfway between a ball's 0 and a disk's 1.
OUTLINE_SPLIT = 0.5
#: The outline decides only when its slope lies more than OUTLINE_SURE standard errors from
#: :data:`OUTLINE_SPLIT` (2: about 98 % one-sided); otherwise the residual rules stand
#: (:func:`usdibl.spatial.light_extraction.shape.prefer_sphere`). Views all about head-on leave
#: log cos(theta) without spread and the error large: no decision.
OUTLINE_SURE = 2.0


#: A disk facing the capture positions (within ``shape.FACING_DEG`` of their mean view) whose
#: plane lies more than LEVEL_DEG from every axis of the room is a ball: lamps are mounted on the
#: room's faces or hang level (the premise of ``fit_rays``' axis candidate), and a disk only faces
#: an arbitrary set of views when the views themselves chose its plane, as a ball's silhouette
#: does. On the family (quick seeds 0 - 23, lights only) the extracted disks lie 0.4 - 2.5 degrees
#: from an axis (seeds 10, 14, 17, 18), the disk fits of its balls 10.6 - 45.7 degrees (13 balls;
#: seed 21's 19 % wall ball at the issue's 256 px mirror ball, kept a disk by the pixel guard:
#: facing 3 degrees, 45.7 off-axis). 10: between the two.
LEVEL_DEG = 10.0


def off_axis_deg(normal: NDArray) -> float:
    """Angle (degrees) between ``normal`` and the nearest world axis."""
    n = np.asarray(normal, np.float64)
    n = n / max(float(np.linalg.norm(n)), 1e-12)
    return math.degrees(math.acos(min(1.0, float(np.max(np.abs(n))))))


def ball_or_disk(best: str, evidence: dict[str, float] | None, shapes: tuple[str, ...] | list[str],
                 facing_deg: float | None = None, normal: NDArray | None = None, facing_max: float = 15.0) -> str:
    """``best`` turned into the ball the views' geometry says it is (both shapes fitted, ``best``
    the disk): where :func:`outline_slope`'s slope is surely a ball's, or, unless it is surely a
    disk's, where the disk faces the views (``facing_deg`` <= ``facing_max``) on a plane more than
    :data:`LEVEL_DEG` off every axis (``normal``). ``best`` as it was otherwise. A ball is left a
    ball even where the slope says disk: the room step turns a ball at a face into the disk on its
    rays' plane (``room._ball_on_face``), which at the issue's full size put family seed 17's
    66 % wall disk 1.0 cm from the truth; made a disk here it lay 2.7 cm off (the whole stage:
    mean error 4.5 -> 5.1 %)."""
    if best != "disk" or not {"disk", "sphere"} <= set(shapes):
        return best
    z = 0.0 if evidence is None else (evidence["slope"] - OUTLINE_SPLIT) / max(evidence["slope_se"], 1e-12)
    if z < -OUTLINE_SURE:
        return "sphere"
    if (z <= OUTLINE_SURE and facing_deg is not None and normal is not None and facing_deg <= facing_max
            and off_axis_deg(normal) > LEVEL_DEG):
        return "sphere"
    return best
