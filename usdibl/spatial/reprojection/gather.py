"""Steps 2 and 3: cast every radiance sample and gather the hits into per-texel robust means.

Each texel keeps the samples whose hit falls in it, down-weighted at grazing incidence by
|n . d|; outliers in log luminance are rejected (:func:`usdibl.spatial.reprojection.robust.robust_means`);
the texel stores the weighted mean, the sample count, the weight and the robust spread of log
luminance. Samples whose pixel footprint overlaps a light's outline before they hit a surface
(a halo the light already carries) are left out.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...capture.colour import luminance_weights
from ..light import AreaLight
from .atlas import MeshAtlas
from .caster import HIT_LIGHT, HIT_MESH, HIT_NONE, Caster, Hits
from . import fill as fill_module
from .fill import opposite_face_fill, pull_push, relight_fill
from .robust import group_inliers, robust_means

__all__ = ["SurfaceTexture", "Reprojection", "reproject"]

log = logging.getLogger("usdibl.spatial.reproject")

#: Floor of |cos| of a sample's ray on a light's plane in the halo test (0.1: a grazing ray's
#: footprint counts at most 10 times its width).
HALO_MIN_COS = 0.1

#: Slack of the halo test's "the plane is reached no later than the hit": 2 footprints plus
#: a millimetre (the plane crossing and the hit are both a footprint wide).
HALO_DEPTH_FOOTPRINTS = 2.0
HALO_DEPTH_SLACK = 1e-3

#: A light's own pixels beyond its fitted outline (a disk fitted as a rect leaves four crescents; an
#: outline a few centimetres small leaves a rim): a surface sample whose ray passes within
#: LAMP_PIXEL_REACH light radii (a rect's: half its diagonal) of the light's centre, no later than
#: that far past its hit, and whose luminance is at least LAMP_PIXEL_SHARE of the light's is left out
#: like the halo. Kept, they paint the surface beside the light and the fill carries them under its
#: outline, where a renderer adds them to the light (lights do not occlude): family seed 13 at full
#: size, its 1.15 m disk as a rect, the ceiling under it read 14.6 nits against 1.2 beside it, 32 %
#: of the error at near_light_1. 0.25: the issue's walls are 20 - 1e4 times darker than its lamps,
#: and a wall 30 cm behind a 34 cm, 1800-nit ball reads about 16 % of it. On (the lead's call,
#: seventh session): full-size seed 13 centre 14.0 -> 1.0 %, seed 4 centre 17.8 -> 2.7 % (8 draws),
#: lat-long seed 1 identical (docs/spatial_family.md, seventh session, HE); the final family checks it.
LAMP_PIXELS = True
LAMP_PIXEL_REACH = 1.5
LAMP_PIXEL_SHARE = 0.25

#: Reject, before the per-texel means, the samples of a capture frame whose view of a block of
#: texels disagrees with the other frames' (:func:`usdibl.spatial.reprojection.robust.group_inliers`):
#: a probe that sees a surface through an occluder the model lacks paints the occluder's
#: radiance on it. Off: at the issue's full sizes it made seeds 9 and 14 worse (over_box_1
#: 1.0 -> 13.3 %, over_box_0 2.5 -> 9.9 %, seed 14's over_box_2 4.5 -> 9.2 %; only seed 14's
#: by_window_0 better, 26.4 -> 24.9 %; not yet explained: perhaps frames that disagree over a
#: block for good reasons, view-dependent misfits of a box; docs/spatial_family.md, seventh session, HG).
CROSS_FRAME_REJECT = False
#: ... the block's side in texels (4: about 6 cm at the full-size texel of 1.4 cm, the size of
#: the painted patches behind a missed box edge; a texel alone has 1 - 3 samples there)
CROSS_FRAME_BLOCK = 4


@dataclass(frozen=True, eq=False)
class SurfaceTexture:
    """The reprojected radiance of one mesh.

    ``radiance`` (H, W, 3) float32 is filled (pull-push) and dilated; ``count``, ``weight``,
    ``variance`` (weighted, of the inliers' luminance, nits^2) and ``spread`` (1.4826 MAD of ln
    luminance over all samples in the texel, before rejection) are the confidence; ``observed``
    marks texels with at least one inlier; ``probes`` counts the distinct capture frames that
    reached the texel.
    """

    name: str
    radiance: NDArray[np.float32]
    count: NDArray[np.float32]
    weight: NDArray[np.float32]
    spread: NDArray[np.float32]
    probes: NDArray[np.float32]
    observed: NDArray[np.bool_]
    stats: Mapping[str, Any] = field(default_factory=dict)
    variance: NDArray[np.float32] | None = None

    #: channel names of :meth:`confidence` (alphabetical, the order OpenEXR stores them in)
    CONFIDENCE_CHANNELS = ("count", "log_spread", "variance", "weight")

    def confidence(self) -> NDArray[np.float32]:
        """(H, W, 4): sample count, log-luminance spread, luminance variance, weight."""
        var = np.zeros_like(self.count) if self.variance is None else self.variance
        return np.stack([self.count, self.spread, var, self.weight], axis=-1).astype(np.float32)


@dataclass(frozen=True, eq=False)
class Reprojection:
    """Everything one reprojection pass produced."""

    textures: tuple[SurfaceTexture, ...]
    hits: Hits
    light_stats: tuple[Mapping[str, Any], ...]
    stats: Mapping[str, Any]


def _halo(lights: Sequence[AreaLight], o: NDArray, d: NDArray, hits: Hits, on_mesh: NDArray,
          solid_angle: ArrayLike | None, footprint_factor: float) -> NDArray:
    """Samples on a mesh whose pixel footprint also saw a light (see :func:`reproject`)."""
    halo = np.zeros(len(o), bool)
    if solid_angle is not None and lights:
        sa = np.asarray(solid_angle, dtype=np.float64).reshape(-1)
        cand = np.flatnonzero(on_mesh)
        for light in lights:
            halo[cand] |= _near_light(light, np.asarray(o[cand], np.float64), np.asarray(d[cand], np.float64),
                                      hits.distance[cand].astype(np.float64), sa[cand], footprint_factor)
    return halo


def _lamp_pixels(lights: Sequence[AreaLight], o: NDArray, d: NDArray, hits: Hits, on_mesh: NDArray, rad: NDArray,
                 luminance: ArrayLike | None) -> NDArray:
    """Surface samples that are a light's own pixels beyond its outline (see :data:`LAMP_PIXELS`)."""
    out = np.zeros(len(o), bool)
    if not LAMP_PIXELS:
        return out
    w = luminance_weights() if luminance is None else np.asarray(luminance, dtype=np.float64)
    y = np.asarray(rad, dtype=np.float64) @ w
    for light in lights:
        y_light = 0.0 if light.radiance is None else float(np.asarray(light.radiance, dtype=np.float64) @ w)
        k = np.flatnonzero(on_mesh & ~out & (y >= LAMP_PIXEL_SHARE * y_light)) if y_light > 0 else []
        if len(k) == 0:
            continue
        q = np.asarray(light.world_from_light, dtype=np.float64)[:3, 3] - np.asarray(o[k], np.float64)
        t = np.einsum("ij,ij->i", q, np.asarray(d[k], np.float64))
        miss = np.sqrt(np.maximum(np.einsum("ij,ij->i", q, q) - t * t, 0.0))
        size = float(light.radius) if light.shape != "rect" else max(float(light.radius), 0.5 * float(np.hypot(
            light.width, light.height)))
        reach = LAMP_PIXEL_REACH * size
        out[k] = (t > 0) & (t <= hits.distance[k] + reach) & (miss <= reach)
    return out


def _texel_keys(atlases: Sequence[MeshAtlas], hits: Hits, idx: NDArray, offsets: NDArray, block: int = 1) -> NDArray:
    """The atlas texel (a key over all atlases, offset by ``offsets``) of each used hit; with
    ``block`` > 1 the block of ``block`` x ``block`` texels (``offsets`` then count blocks)."""
    keys = np.zeros(len(idx), np.int64)
    for i, a in enumerate(atlases):
        sel = hits.target[idx] == i
        if not sel.any():
            continue
        j = idx[sel]
        f = a.faces[hits.tri[j]]
        u, v = hits.bary[j, 0:1].astype(np.float64), hits.bary[j, 1:2].astype(np.float64)
        uv = (1.0 - u - v) * a.uv[f[:, 0]] + u * a.uv[f[:, 1]] + v * a.uv[f[:, 2]]
        ix = np.clip(np.floor(uv[:, 0] * a.width).astype(np.int64), 0, a.width - 1) // block
        iy = np.clip(np.floor(uv[:, 1] * a.height).astype(np.int64), 0, a.height - 1) // block
        keys[sel] = offsets[i] + iy * -(-a.width // block) + ix
    return keys


def _cross_frame(atlases: Sequence[MeshAtlas], hits: Hits, idx: NDArray, rad: NDArray, fr: NDArray,
                 reject_k: float, luminance: ArrayLike | None) -> NDArray:
    """The used hits ``idx`` less, with :data:`CROSS_FRAME_REJECT`, the frames that disagree with
    the other frames over a block of :data:`CROSS_FRAME_BLOCK` texels (see the constant)."""
    if not CROSS_FRAME_REJECT or not len(idx):
        return idx
    b = CROSS_FRAME_BLOCK
    boff = np.cumsum([0] + [-(-a.width // b) * -(-a.height // b) for a in atlases])
    keep = group_inliers(_texel_keys(atlases, hits, idx, boff, block=b), rad[idx], fr[idx],
                         reject_k=reject_k, luminance=luminance)
    return idx[keep]


def _surface_textures(atlases: Sequence[MeshAtlas], stats: Mapping[str, Any], hits: Hits, idx: NDArray,
                      offsets: NDArray) -> list[SurfaceTexture]:
    """One filled texture per atlas from the robust means."""
    textures = []
    for i, a in enumerate(atlases):
        sl = slice(int(offsets[i]), int(offsets[i + 1]))
        shape = (a.height, a.width)
        mean = stats["mean"][sl].reshape(shape + (3,))
        count = stats["count"][sl].reshape(shape)
        weight = stats["weight"][sl].reshape(shape)
        observed = count > 0
        filled = pull_push(mean, observed.astype(np.float64))
        n_hits = int(np.count_nonzero(hits.target[idx] == i))
        cov = float(observed[a.chart].mean()) if a.chart.any() else 0.0
        textures.append(SurfaceTexture(
            a.name, filled, count.astype(np.float32), weight.astype(np.float32),
            stats["spread"][sl].reshape(shape).astype(np.float32),
            stats["probes"][sl].reshape(shape).astype(np.float32), observed,
            {"samples": n_hits, "texels": int(a.chart.sum()), "observed_fraction": cov,
             "size": [a.width, a.height], "texel_size": a.texel_size},
            stats["variance"][sl].reshape(shape).astype(np.float32)))
    return textures


def _relit(atlases: Sequence[MeshAtlas], textures: list[SurfaceTexture], lights: Sequence[AreaLight],
           light_stats: Sequence[Mapping[str, Any]], rad: NDArray, hits: Hits) -> list[SurfaceTexture]:
    """With :data:`usdibl.spatial.reprojection.fill.OPPOSITE_FACE_FILL`, a box face no probe saw
    filled from its opposite face (:func:`opposite_face_fill`); with
    :data:`usdibl.spatial.reprojection.fill.RELIGHT_FILL`, the textures with the texels far
    from every observation re-lit (:func:`relight_fill`; a light without a radiance yet brings its
    samples' robust mean, as the stage later gives it; a ray that leaves the model brings the
    mean of the samples that left it)."""
    if fill_module.OPPOSITE_FACE_FILL:
        textures = [_opposite(a, t) for a, t in zip(atlases, textures)]
    if not fill_module.RELIGHT_FILL:
        return textures
    lights = [lt if lt.radiance is not None else replace(lt, radiance=np.asarray(st["measured_radiance"], np.float32))
              for lt, st in zip(lights, light_stats)]
    escaped = rad[hits.kind == HIT_NONE]
    escape = escaped.astype(np.float64).mean(0) if len(escaped) else np.zeros(3)
    rad, relit = relight_fill(atlases, [t.radiance for t in textures], [t.observed for t in textures],
                              Caster(atlases, lights), lights, escape)
    return [replace(t, radiance=r, stats={**t.stats, "relit_points": n}) for t, r, n in zip(textures, rad, relit)]


def _opposite(atlas: MeshAtlas, tex: SurfaceTexture) -> SurfaceTexture:
    """One texture with :func:`opposite_face_fill` applied."""
    r, n = opposite_face_fill(atlas, tex.radiance, tex.observed)
    return replace(tex, radiance=r, stats={**tex.stats, "opposite_face_texels": n}) if n else tex


def _light_stats(lights: Sequence[AreaLight], hits: Hits, rad: NDArray, reject_k: float,
                 luminance: ArrayLike | None) -> list[dict[str, Any]]:
    """Per light: the samples that hit it and their robust mean radiance."""
    light_stats = []
    for i, light in enumerate(lights):
        sel = (hits.kind == HIT_LIGHT) & (hits.target == i)
        n = int(sel.sum())
        if n:
            r = robust_means(np.zeros(n, np.int64), rad[sel], np.ones(n), 1, reject_k=reject_k, luminance=luminance)
            measured = r["mean"][0].astype(np.float32)
        else:
            measured = np.zeros(3, np.float32)
        light_stats.append({"name": light.name, "samples": n, "measured_radiance": measured.tolist(),
                            "authored_radiance": None if light.radiance is None else
                            np.asarray(light.radiance, dtype=float).tolist()})
    return light_stats


def reproject(
    atlases: Sequence[MeshAtlas],
    lights: Sequence[AreaLight],
    origins: ArrayLike,
    dirs: ArrayLike,
    radiance: ArrayLike,
    frames: ArrayLike | None = None,
    *,
    caster: Caster | None = None,
    reject_k: float = 3.0,
    min_cos: float = 0.05,
    solid_angle: ArrayLike | None = None,
    footprint_factor: float = 0.75,
    luminance: ArrayLike | None = None,
) -> Reprojection:
    """Cast every radiance sample and build one texture per mesh.

    Parameters
    ----------
    atlases : sequence of MeshAtlas
    lights : sequence of AreaLight
        Area lights the samples may hit first (their samples go to ``light_stats``).
    origins, dirs, radiance : (N, 3) array_like
        The radiance samples (world origins, unit directions, RGB nits).
    frames : (N,) int, optional
        Capture frame of each sample (distinct probes per texel).
    caster : Caster, optional
        Reuse an Embree scene of exactly these atlases and lights.
    reject_k : float
        Outlier threshold in robust standard deviations (see :func:`robust_means`).
    min_cos : float
        Hits more grazing than this |n . d| are not used (their footprint is unbounded).
    solid_angle : (N,) array_like, optional
        Solid angle of each sample's pixel. With it, a sample that hits a surface within
        ``footprint_factor`` pixel footprints of a light's edge is not used on the surface:
        its pixel also saw the light (the panorama's pixel filter blends them), and the light
        already carries that energy; keeping it would paint a bright halo around every light
        and count its edge twice.
    luminance : (3,) array_like, optional
        Luminance weights of the working space for the robust means
        (:func:`usdibl.capture.colour.luminance_weights`; default: of ``lin_rec709_scene``).

    Returns
    -------
    Reprojection

    Notes
    -----
    The halo test intersects each surface sample's ray with each light's plane: when the plane
    is reached no later than the hit (the light is not hidden behind the surface) and the
    crossing lies within ``footprint_factor * sqrt(w) * t / |cos|`` of the light's outline
    (w the pixel's solid angle, t the distance, cos the incidence on the light's plane), the
    sample is dropped (``stats["light_halo_dropped"]``).
    """
    o = np.asarray(origins)
    d = np.asarray(dirs)
    rad = np.asarray(radiance, dtype=np.float32)
    caster = caster or Caster(atlases, lights)
    hits = caster.cast(o, d)
    fr = np.zeros(len(o), np.int64) if frames is None else np.asarray(frames, dtype=np.int64)
    offsets = np.cumsum([0] + [a.width * a.height for a in atlases])
    on_mesh = (hits.kind == HIT_MESH) & (hits.cos >= min_cos)
    halo = _halo(lights, o, d, hits, on_mesh, solid_angle, footprint_factor) | _lamp_pixels(lights, o, d, hits, on_mesh, rad,
                                                                                        luminance)
    on_mesh &= ~halo
    idx = _cross_frame(atlases, hits, np.flatnonzero(on_mesh), rad, fr, reject_k, luminance)
    keys = _texel_keys(atlases, hits, idx, offsets)
    stats = robust_means(keys, rad[idx], hits.cos[idx], int(offsets[-1]), reject_k=reject_k, groups=fr[idx],
                         luminance=luminance)
    light_stats = _light_stats(lights, hits, rad, reject_k, luminance)
    textures = _relit(atlases, _surface_textures(atlases, stats, hits, idx, offsets), lights, light_stats, rad, hits)
    summary = {"samples": int(len(o)), "on_meshes": int(on_mesh.sum()),
               "grazing_dropped": int(((hits.kind == HIT_MESH) & (hits.cos < min_cos)).sum()),
               "on_lights": int((hits.kind == HIT_LIGHT).sum()), "escaped": int((hits.kind == HIT_NONE).sum()),
               "rejected_outliers": int(stats["rejected"]), "light_halo_dropped": int(halo.sum())}
    log.info("reprojection: %d samples, %d on meshes, %d on lights, %d escaped, %d outliers rejected",
             summary["samples"], summary["on_meshes"], summary["on_lights"], summary["escaped"],
             summary["rejected_outliers"])
    return Reprojection(tuple(textures), hits, tuple(light_stats), summary)


def _near_light(light: AreaLight, o: NDArray, d: NDArray, t_hit: NDArray, sa: NDArray, factor: float) -> NDArray:
    """Rays whose pixel footprint overlaps the light's outline before they hit (see reproject)."""
    m = np.asarray(light.world_from_light, dtype=np.float64)
    c = m[:3, 3]
    ex = m[:3, 0] / np.linalg.norm(m[:3, 0])
    ey = m[:3, 1] / np.linalg.norm(m[:3, 1])
    n = np.cross(ex, ey)
    dn = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((c - o) @ n) / dn
    cosn = np.maximum(np.abs(dn), HALO_MIN_COS)
    reach = factor * np.sqrt(sa) * np.abs(t) / cosn
    ok = np.isfinite(t) & (t > 0) & (t <= t_hit + HALO_DEPTH_FOOTPRINTS * reach + HALO_DEPTH_SLACK)
    p = o + np.nan_to_num(t)[:, None] * d - c
    x, y = p @ ex, p @ ey
    if light.shape == "rect":
        dist = np.hypot(np.maximum(np.abs(x) - 0.5 * light.width, 0.0), np.maximum(np.abs(y) - 0.5 * light.height, 0.0))
    elif light.shape == "disk":
        dist = np.maximum(np.hypot(x, y) - light.radius, 0.0)
    else:  # sphere: distance of the ray to the centre, less the radius
        q = o - c
        b = np.einsum("ij,ij->i", q, d)
        dist = np.maximum(np.sqrt(np.maximum(np.einsum("ij,ij->i", q, q) - b * b, 0.0)) - light.radius, 0.0)
        t = -b
        ok = (t > 0) & (t <= t_hit)
        reach = factor * np.sqrt(sa) * np.maximum(t, 0.0)
    return ok & (dist <= reach)

