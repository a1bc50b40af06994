"""Area lights found as emitters on the reprojected textures (when no lights layer provides them).

Connected texels far brighter than the scene become a rectangle light in front of the surface,
with the energy of those texels, and the texels are refilled from their surroundings so
nothing is counted twice.
"""
from __future__ import annotations

import logging
from dataclasses import replace
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from ...capture.colour import luminance_weights
from ..light import AreaLight
from .atlas import MeshAtlas
from .fill import pull_push
from .gather import SurfaceTexture

__all__ = ["lights_from_textures"]

log = logging.getLogger("usdibl.spatial.reproject")

#: The emitter's extent is where it covers most of a texel: texels at or above half its peak,
#: the peak being the region's 95th percentile of luminance (a few hot texels do not set it).
PEAK_PERCENTILE = 95
EXTENT_SHARE_OF_PEAK = 0.5

#: Texels of the ring around an emitter that estimate the surface behind it (2 texels beyond
#: the region grown by one).
BEHIND_RING_TEXELS = 2

_EIGHT = np.ones((3, 3))   # 8-connectivity / one-texel dilation

#: Below this length (unitless: axes are unit vectors) a fitted normal or in-plane axis is
#: degenerate (a one-texel core has no principal axis; opposed normals cancel).
DEGENERATE_AXIS = 1e-9


def _in_plane_axis(q: NDArray, n: NDArray) -> tuple[NDArray, bool]:
    """The principal in-plane axis of the points ``q`` (centred, in the plane of unit ``n``), and
    whether it was degenerate (all points at one place): then any tangent of ``n`` serves, the
    one from the world axis least aligned with ``n``."""
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    ex = vt[0] - (vt[0] @ n) * n
    norm = float(np.linalg.norm(ex))
    if norm > DEGENERATE_AXIS:
        return ex / norm, False
    ex = np.cross(n, np.eye(3)[int(np.argmin(np.abs(n)))])
    return ex / np.linalg.norm(ex), True


def _emitter(a: MeshAtlas, tex: SurfaceTexture, region: NDArray, lum: NDArray, level: float, offset: float,
             index: int) -> tuple[AreaLight, NDArray] | None:
    """The rectangle light of one emissive region, and the texels it takes (the region grown by one);
    None (logged) where the region's normals cancel and it has no plane."""
    # the extent is where the emitter covers most of a texel: half its peak; the pixel
    # footprints of the samples blur its edges, but the power of the whole region is kept
    peak = float(np.percentile(lum[region], PEAK_PERCENTILE))
    core = region & (lum >= EXTENT_SHARE_OF_PEAK * peak)
    p = a.texel_world[core].astype(np.float64)
    n = a.texel_normal[core].astype(np.float64).mean(axis=0)
    n_len = float(np.linalg.norm(n))
    if not n_len > DEGENERATE_AXIS:
        log.warning("%s: emissive region %d skipped: its texels' normals cancel (no plane)", a.name, index)
        return None
    n /= n_len
    c = p.mean(axis=0)
    q = p - c
    q -= np.outer(q @ n, n)
    ex, degenerate = _in_plane_axis(q, n)
    if degenerate:
        log.info("%s: emitter %d covers one texel: its axes are the surface's tangents", a.name, index)
    ey = np.cross(n, ex)
    su, sv = q @ ex, q @ ey
    u0, u1 = su.min() - 0.5 * a.texel_size, su.max() + 0.5 * a.texel_size
    v0, v1 = sv.min() - 0.5 * a.texel_size, sv.max() + 0.5 * a.texel_size
    width, height = float(u1 - u0), float(v1 - v0)
    centre = c + 0.5 * (u0 + u1) * ex + 0.5 * (v0 + v1) * ey + offset * n
    grown = ndimage.binary_dilation(region, structure=_EIGHT) & a.chart
    power = (tex.radiance[grown].astype(np.float64) * a.texel_size ** 2).sum(axis=0)
    # power of the surface behind, estimated from the surroundings, is not the light's
    ring = ndimage.binary_dilation(grown, structure=_EIGHT, iterations=BEHIND_RING_TEXELS) & a.chart & ~grown
    behind = tex.radiance[ring].astype(np.float64).mean(axis=0) if ring.any() else np.zeros(3)
    rad = np.maximum(power / (width * height) - behind * (grown.sum() * a.texel_size ** 2) / (width * height),
                     0.0)
    m = np.eye(4)
    # local X = ex, local Y = ey, local Z = -(emission) = -n: X x Y = Z must hold
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ex, -ey, -n, centre
    if np.linalg.det(m[:3, :3]) < 0:
        m[:3, 1] = ey
    light = AreaLight(shape="rect", world_from_light=m, width=width, height=height, radiance=rad.astype(np.float32),
                      name=f"{a.name}_emitter_{index:02d}", provenance="texture",
                      stats={"mesh": a.name, "texels": int(region.sum()), "area": width * height,
                             "threshold_nits": level, "power": power.tolist()})
    return light, grown


def lights_from_textures(atlases: Sequence[MeshAtlas], textures: Sequence[SurfaceTexture], *,
                         factor: float = 50.0, min_radiance: float = 20.0, min_area: float = 0.01,
                         offset: float = 0.002, luminance: ArrayLike | None = None
                         ) -> tuple[list[AreaLight], list[SurfaceTexture]]:
    """Emitters on the textures as rectangle lights; their texels refilled from around them.

    A texel is emissive when its radiance luminance exceeds ``factor`` times the median of
    all observed texels of the scene and ``min_radiance`` nits. Each 8-connected emissive
    region of at least ``min_area`` becomes a :class:`~usdibl.spatial.light.AreaLight` ``offset`` in front of its
    surface, spanning the extent of its texels brighter than half the region's peak (the
    samples' pixel footprints blur the edges) along their principal in-plane axes, with the
    region's total power (sum of texel radiance x texel area, less the surface behind it)
    spread over the rectangle, so the emitted energy is kept. The region (grown by one texel)
    is then emptied and refilled by pull-push from its surroundings: the surface behind a
    light is not counted twice.

    ``luminance`` are the working space's luminance weights
    (:func:`usdibl.capture.colour.luminance_weights`; default: of ``lin_rec709_scene``).

    Returns
    -------
    lights, textures (with emitter texels refilled)
    """
    lum_w = luminance_weights() if luminance is None else np.asarray(luminance, dtype=np.float64)
    obs = np.concatenate([(t.radiance[t.observed] @ lum_w) for t in textures if t.observed.any()] or [np.zeros(1)])
    level = max(float(min_radiance), float(factor) * float(np.median(obs)))
    lights: list[AreaLight] = []
    new_textures: list[SurfaceTexture] = []
    for a, tex in zip(atlases, textures):
        lum = tex.radiance @ lum_w
        hot = a.chart & tex.observed & (lum > level)
        if not hot.any():
            new_textures.append(tex)
            continue
        lab, nlab = ndimage.label(hot, structure=_EIGHT)
        cleared = np.zeros_like(hot)
        for k in range(1, nlab + 1):
            region = lab == k
            area = float(region.sum()) * a.texel_size ** 2
            if area < min_area:
                continue
            found = _emitter(a, tex, region, lum, level, offset, len(lights))
            if found is None:
                continue
            light, grown = found
            lights.append(light)
            cleared |= grown
        if cleared.any():
            keep = tex.observed & ~cleared
            filled = pull_push(np.where(keep[..., None], tex.radiance, 0.0), keep.astype(np.float64))
            tex = replace(tex, radiance=filled, observed=keep,
                          stats={**dict(tex.stats), "emitter_texels_refilled": int(cleared.sum())})
        new_textures.append(tex)
    if lights:
        log.info("found %d emitter(s) on the textures (threshold %.3g nits)", len(lights), level)
    return lights, new_textures
