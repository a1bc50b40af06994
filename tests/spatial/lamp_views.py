"""Analytic lamp views shared by the light-detection tests (not a test module).

A ball or a disk of known centre and radius in front of a uniform wall, seen by probes as
2 x 2 supersampled pixels of a given angle, with optional stray bright rays beside it (another
lamp's, or the glow a bright threshold takes in): the rays a detection step receives.
"""
from __future__ import annotations

import math

import numpy as np

from usdibl.spatial.light_extraction.rays import RaySet
from usdibl.spatial.light_extraction.vectors import perp_frame

#: The lamp's and the wall's luminance (the issue's contrast, 100 x).
LAMP_Y, WALL_Y = 100.0, 1.0


def lamp_hits(shape, o, d, c, r, n):
    """Whether the rays (o, d) hit the ball, or the disk's front (normal n), of centre c, radius r."""
    if shape == "sphere":
        w = c - o
        t = np.einsum("ij,ij->i", w, d)
        return (t > 0) & (np.einsum("ij,ij->i", w, w) - t * t <= r * r)
    dn = d @ n
    t = ((c - o) @ n) / np.where(np.abs(dn) > 1e-12, dn, 1e-12)
    return (t > 0) & (dn < 0) & (np.linalg.norm(o + t[:, None] * d - c, axis=1) <= r)


def lamp_rays(probes, shape, c, r, n, pix_deg, stray_share, seed=0):
    """Each probe's pixels (2 x 2 supersampled) around its view of the light, 3 radii wide, and
    ``stray_share`` x the bright pixels of stray bright rays passing 1.3 - 3 radii off the light
    (another lamp's, or the glow a bright threshold takes in), their capture positions."""
    rng = np.random.default_rng(seed)
    a = math.radians(pix_deg)
    o_all, d_all, y_all, f_all = [], [], [], []
    for k, p in enumerate(probes):
        w = c - p
        dist = float(np.linalg.norm(w))
        w = w / dist
        u, v = perp_frame(w)
        m = int(math.ceil(3.0 * r / dist / a))
        gu, gv = (g.ravel() for g in np.meshgrid(np.arange(-m, m + 1) * a, np.arange(-m, m + 1) * a))

        def dirs(du, dv, gu=gu, gv=gv, w=w, u=u, v=v):
            d = w[None] + np.tan(gu + du * a)[:, None] * u + np.tan(gv + dv * a)[:, None] * v
            return d / np.linalg.norm(d, axis=1, keepdims=True)

        o = np.repeat(p[None], gu.size, 0)
        cov = sum(lamp_hits(shape, o, dirs(du, dv), c, r, n) for du in (-0.25, 0.25) for dv in (-0.25, 0.25)) / 4.0
        y = cov * LAMP_Y + (1 - cov) * WALL_Y
        d = dirs(0.0, 0.0)
        rho = np.hypot(np.tan(gu), np.tan(gv)) * dist
        ring = np.flatnonzero((rho > 1.3 * r) & (rho < 3.0 * r))
        stray = rng.choice(ring, size=min(ring.size, int(stray_share * np.count_nonzero(cov > 0.5))), replace=False)
        y[stray] = LAMP_Y
        o_all.append(o)
        d_all.append(d)
        y_all.append(y)
        f_all.append(np.full(y.size, k))
    y = np.concatenate(y_all)
    rays = RaySet(np.arange(y.size), np.concatenate(o_all), np.concatenate(d_all), y, np.repeat(y[:, None], 3, 1),
                  np.full(y.size, a * a))
    return rays, np.concatenate(f_all)


def rect_hits(o, d, centre, normal, ex, ey, w, h):
    """Whether the rays (o, d) hit the front (``normal``) of the w x h rect at ``centre`` (axes ex, ey)."""
    dn = d @ normal
    t = ((centre - o) @ normal) / np.where(dn == 0, 1e-30, dn)
    q = o + t[:, None] * d - centre
    return (t > 0) & (dn < 0) & (np.abs(q @ ex) <= 0.5 * w) & (np.abs(q @ ey) <= 0.5 * h)


def rect_lamp_samples(probes, centre, normal, ex, ey, w, h, *, pix_deg, lamp_y, surround_y, sub=4, reach=1.5):
    """Radiance samples of an analytic rect lamp on a uniform surround: each probe's pixels on a
    gnomonic grid of ``pix_deg`` steps about its view of the lamp, ``reach`` x the lamp's diagonal
    wide, each pixel ``sub`` x ``sub`` supersampled (its luminance the covered share of the lamp's
    plus the rest the surround's), with the gnomonic pixels' solid angles and the probes as frames;
    the fields :class:`~usdibl.spatial.light_extraction.rays.SampleSet` reads."""
    from types import SimpleNamespace

    a = math.radians(pix_deg)
    o_all, d_all, y_all, sa_all, f_all = [], [], [], [], []
    for k, p in enumerate(probes):
        wv = centre - p
        dist = float(np.linalg.norm(wv))
        wv = wv / dist
        u, v = perp_frame(wv)
        m = int(math.ceil(reach * math.hypot(w, h) / dist / a))
        gu, gv = (g.ravel() for g in np.meshgrid(np.arange(-m, m + 1) * a, np.arange(-m, m + 1) * a))

        def dirs(du, dv, gu=gu, gv=gv, wv=wv, u=u, v=v):
            d = wv[None] + np.tan(gu + du * a)[:, None] * u + np.tan(gv + dv * a)[:, None] * v
            return d / np.linalg.norm(d, axis=1, keepdims=True)

        o = np.repeat(p[None], gu.size, 0)
        offs = (np.arange(sub) + 0.5) / sub - 0.5
        cov = sum(rect_hits(o, dirs(du, dv), centre, normal, ex, ey, w, h) for du in offs for dv in offs) / sub ** 2
        tu, tv = np.tan(gu), np.tan(gv)
        sa = a * a / (np.cos(gu) ** 2 * np.cos(gv) ** 2) / (1 + tu * tu + tv * tv) ** 1.5
        o_all.append(o)
        d_all.append(dirs(0.0, 0.0))
        y_all.append(cov * lamp_y + (1 - cov) * surround_y)
        sa_all.append(sa)
        f_all.append(np.full(gu.size, k))
    y = np.concatenate(y_all)
    return SimpleNamespace(origins=np.concatenate(o_all), dirs=np.concatenate(d_all),
                           radiance=np.repeat(y[:, None], 3, axis=1), solid_angle=np.concatenate(sa_all),
                           frame=np.concatenate(f_all))
