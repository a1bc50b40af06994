"""The radiance samples as light extraction uses them (steps 5 to 8).

:class:`SampleSet` prepares the samples once (float64 rays, luminance, captured energy, which
light claimed each ray); :class:`RaySet` is the subset near one region.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError
from .threshold import volume_weights
from .vectors import normalised

__all__ = ["RaySet", "SampleSet", "subsample_rays", "plane_hits", "line_distance", "GRAZING_COS"]

#: A frame whose ray origins spread further than this from their centre (metres) is searched
#: ray by ray in :meth:`SampleSet.near` (a mirror ball's origins lie on the ball, centimetres
#: apart; samples without frames share frame 0 across every position).
MAX_CONE_SPREAD_M = 0.5

#: Smallest |cos| between a ray and a plane for its hit to be used by the plane search (0.1:
#: about 84 degrees; a more grazing hit lands far from where it crossed the cone).
GRAZING_COS = 0.1


class RaySet:
    """Samples near a region: sample indices, origins, unit directions, luminance, RGB, solid angle."""

    def __init__(self, idx: NDArray, o: NDArray, d: NDArray, y: NDArray, rgb: NDArray, sa: NDArray) -> None:
        self.idx, self.o, self.d, self.y, self.rgb, self.sa = idx, o, d, y, rgb, sa

    def __len__(self) -> int:
        return int(self.idx.size)

    def subset(self, k: NDArray) -> "RaySet":
        return RaySet(self.idx[k], self.o[k], self.d[k], self.y[k], self.rgb[k], self.sa[k])


class SampleSet:
    """Radiance samples prepared once: float64 rays, luminance, the captured energy, claims."""

    def __init__(self, samples: Any, weights: ArrayLike | None = None) -> None:
        self.o = np.ascontiguousarray(samples.origins, dtype=np.float64).reshape(-1, 3)
        self.d = normalised(np.ascontiguousarray(samples.dirs, dtype=np.float64).reshape(-1, 3))
        self.rgb = np.ascontiguousarray(samples.radiance, dtype=np.float64).reshape(-1, 3)
        self.sa = np.ascontiguousarray(samples.solid_angle, dtype=np.float64).reshape(-1)
        n = self.o.shape[0]
        if self.d.shape[0] != n or self.rgb.shape[0] != n or self.sa.shape[0] != n:
            raise VolumeError("radiance samples: origins, dirs, radiance and solid_angle differ in length")
        self.weights = volume_weights(weights)     # the luminance weights of ``y``
        self.y = self.rgb @ self.weights
        self.valid = (np.isfinite(self.o).all(axis=1) & np.isfinite(self.d).all(axis=1) & np.isfinite(self.y)
                      & np.isfinite(self.sa) & (np.linalg.norm(self.d, axis=1) > 0))
        self.energy = np.where(self.valid, np.maximum(self.y, 0.0) * np.maximum(self.sa, 0.0), 0.0)
        self.total_energy = float(self.energy.sum())
        self.claimed = np.zeros(n, dtype=np.int32)
        frame = getattr(samples, "frame", None)
        self.frame = (np.zeros(n, np.int64) if frame is None
                      else np.ascontiguousarray(frame, dtype=np.int64).reshape(-1))
        fp = getattr(samples, "footprint", None)  # a pixel's long side (radians; a mirror ball's rim), or None
        self.long_side = None if fp is None else np.ascontiguousarray(fp, dtype=np.float64).reshape(-1)
        self._cones: list[tuple[NDArray, NDArray, float, Any]] | None = None

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def footprint(self, idx: NDArray) -> NDArray:
        """Half-diagonal (radians) of each sample's pixel footprint, from its solid angle and the
        nearest sample of the same frame (a lat-long pixel near a pole is long and thin: its long
        side is solid angle / short side)."""
        from scipy.spatial import cKDTree

        idx = np.asarray(idx, dtype=np.int64)
        sa = np.maximum(self.sa[idx], 0.0)
        p_min = np.sqrt(sa)
        fr = self.frame[idx]
        for f in np.unique(fr):
            k = np.flatnonzero(fr == f)
            if k.size < 2:
                continue
            dist, _ = cKDTree(self.d[idx[k]]).query(self.d[idx[k]], k=2)
            nn = dist[:, 1]
            ok = nn > 0
            p_min[k[ok]] = nn[ok]
        p_min = np.maximum(p_min, 1e-12)         # no zero-width pixel (solid angle 0)
        p_max = np.maximum(sa / p_min, p_min)
        return 0.5 * np.sqrt(p_min * p_min + p_max * p_max)

    def _frame_cones(self) -> list[tuple[NDArray, NDArray, float, Any]]:
        """Per capture frame: its valid rays' indices, their origins' centre and spread (metres)
        and a k-d tree of their directions (built once, on the first :meth:`near`)."""
        if self._cones is None:
            from scipy.spatial import cKDTree

            cones = []
            valid = np.flatnonzero(self.valid)
            order = valid[np.argsort(self.frame[valid], kind="stable")]     # each frame's rays ascending
            _, starts = np.unique(self.frame[order], return_index=True)
            for k in np.split(order, starts[1:]):
                centre = self.o[k].mean(axis=0)
                spread = float(np.sqrt(np.max(np.sum((self.o[k] - centre) ** 2, axis=1))))
                cones.append((k, centre, spread, cKDTree(self.d[k]) if spread <= MAX_CONE_SPREAD_M else None))
            self._cones = cones
        return self._cones

    def _candidates(self, c: NDArray, radius: float) -> NDArray:
        """Indices (ascending) of every valid ray that may pass within ``radius`` of c: per frame,
        the directions within the cone from the frame's origins that holds all such rays."""
        out = []
        for k, centre, spread, tree in self._frame_cones():
            dist = float(np.linalg.norm(c - centre))
            if tree is None or dist - spread <= radius:       # c among (or next to) the origins
                out.append(k)
                continue
            # a ray from within `spread` of the centre that passes within `radius` of c leaves at
            # most asin(radius / (dist - spread)) + asin(spread / dist) from the centre's view of c
            ang = math.asin(min(1.0, radius / (dist - spread))) + math.asin(min(1.0, spread / dist))
            chord = 2.0 * math.sin(min(ang, math.pi) / 2.0) * (1.0 + 1e-9) + 1e-12
            hit = tree.query_ball_point((c - centre) / dist, chord)
            if hit:
                out.append(k[np.asarray(hit, dtype=np.int64)])
        return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)

    def near(self, c: NDArray, radius: float) -> RaySet:
        """Unclaimed valid rays whose forward half-line passes within ``radius`` of c.

        Notes
        -----
        The exact test (distance of the forward half-line from c) runs on the rays of each frame
        whose directions lie in the cone that holds every ray passing that close
        (:meth:`_candidates`), not on all rays: the same rays, in the same order, at a fraction of
        the cost (family seed 11: 465 calls over 3.5 M rays took 287 of the extraction's 513 s).
        """
        c = np.asarray(c, dtype=np.float64)
        idx = self._passing(c, float(radius), self._candidates(c, float(radius)))
        return RaySet(idx, self.o[idx], self.d[idx], self.y[idx], self.rgb[idx], self.sa[idx])

    def near_exhaustive(self, c: NDArray, radius: float) -> NDArray[np.int64]:
        """The indices :meth:`near` returns, by the exact test over every ray (its reference: the
        tests and ``usdibl bench focal`` compare the two)."""
        c = np.asarray(c, dtype=np.float64)
        return self._passing(c, float(radius), np.flatnonzero(self.valid))

    def _passing(self, c: NDArray, radius: float, cand: NDArray) -> NDArray[np.int64]:
        """Those of the valid rays ``cand`` (ascending) that are unclaimed and whose forward
        half-line passes within ``radius`` of c."""
        w = c - self.o[cand]
        tt = np.einsum("ij,ij->i", w, self.d[cand])
        dist2 = np.einsum("ij,ij->i", w, w) - tt * tt
        return cand[(tt > 0) & (dist2 < radius * radius) & (self.claimed[cand] == 0)]


def subsample_rays(rays: RaySet, limit: int) -> RaySet:
    """At most ``limit`` rays, evenly spaced in index order (deterministic)."""
    if len(rays) <= limit:
        return rays
    return rays.subset(np.linspace(0, len(rays) - 1, limit).astype(np.int64))


def plane_hits(rays: RaySet, p0: NDArray, n: NDArray, u: NDArray, v: NDArray, min_cos: float = GRAZING_COS
               ) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Hits of rays with the plane (p0, n) at t > 0 and |cos| >= min_cos: (selector, t, a, b,
    cos) with (a, b) in the plane's (u, v) frame and cos = d . n."""
    m = np.stack([n, u, v], axis=1)
    om = rays.o @ m - p0 @ m                  # origin relative to p0, in (n, u, v)
    dm = rays.d @ m
    dn = dm[:, 0]
    ok = np.abs(dn) >= min_cos
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -om[:, 0] / np.where(ok, dn, 1.0)
    ok &= t > 0
    sel = np.flatnonzero(ok)
    t = t[sel]
    a = om[sel, 1] + t * dm[sel, 1]
    b = om[sel, 2] + t * dm[sel, 2]
    return sel, t, a, b, dn[sel]


def line_distance(rays: RaySet, c: NDArray) -> NDArray:
    """Distance of each forward half-line from c (inf where c is behind the origin)."""
    w = c - rays.o
    tt = np.einsum("ij,ij->i", w, rays.d)
    dist = np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w) - tt * tt, 0.0))
    return np.where(tt > 0, dist, np.inf)

