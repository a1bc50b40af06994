"""Diffuse reflectance of the reconstructed set: rho = pi L / E per texel (one gather).

The spatial model knows, for every texel of the UV-atlased geometry, the radiance L leaving it
(the reprojected samples, :mod:`usdibl.spatial.reprojection`). The irradiance E arriving there
comes from the extracted area lights, the far field seen through the openings and the other
surfaces of the model. Tracing E (Embree) and dividing gives the Lambertian albedo
rho = pi L / E that a renderer needs to make the set take part in the render: with it, CG
objects shadow the set and bounce light onto it (Debevec 1998).

Notes
-----
**Why one gather suffices (no fixed point).** The radiance measured on another surface y is
its *total* outgoing radiance, L(y) = L_e(y) + rho(y)/pi E(y), with every bounce already in
it: the capture saw the scene after the light had interreflected to equilibrium. Radiance is
invariant along an unoccluded ray, so the radiance arriving at x from y is exactly the
measured L(y). E(x) = integral over the hemisphere of L_i cos is therefore complete after one
gather over the measured radiance; no unknown reflectance appears on its right-hand side. The
fixed point rho -> L -> E -> rho of a rendering solve (where L of the other surfaces is
*predicted* from their rho) is only needed when the incoming radiance is modelled rather
than measured; here re-rendering the solved rho reproduces the measured L by construction,
up to the gather's noise and the texture's resolution (tested in tests/spatial).

**Estimator.** E = E_direct + E_indirect, per RGB channel, float64 sums:

- E_direct: for each area light, ``light_samples`` stratified points on its area (rect:
  jittered grid; disk: concentric map of a jittered grid; sphere: uniform on the sphere),
  ``L_light cos_x cos_l / d^2 * A / M`` with one Embree shadow ray each (occluded by any mesh
  nearer than the light). A light's ``radiance`` (its texture's mean) is used.
- E_indirect: ``hemisphere`` = k^2 cosine-weighted, stratified directions (Malley's method on
  a jittered k x k grid); a ray that meets a mesh returns that mesh's texel radiance at the hit,
  one that leaves the model returns the far field there (0 where its mask is off), one that meets
  a light returns 0 (lights are counted in E_direct). With pdf cos/pi, E = pi mean(L_i).

E's confidence is the sample variance of the per-sample estimates divided by their number
(an upper bound for stratified sampling); L's is the texel's luminance variance over its
inlier samples divided by their count. Both combine (first order) into rho's relative error.

**Out of range.** rho outside [0, 1] in any channel (or E <= 0 where L > 0) cannot be a
passive diffuse surface: an unmodelled light (a practical the extraction missed, a light
textured onto the wall as radiance), a surface in the wrong place (E traced from the wrong
point) or a non-Lambertian surface seen at a highlight. Such texels are clamped to [0, 1],
counted per mesh and flagged in the confidence texture; callers should read the counts.

**Unmodelled emitters (a second pass).** A light the extraction missed is, to the model, a
patch of surface whose radiance no modelled light explains: its first-pass rho is far above
one (:data:`EMITTER_RHO`). Its light still reaches the other texels through the hemisphere
gather, but a small bright patch met by a few of 64 rays makes their E noisy and, in the median,
low. So when such texels exist a second pass samples them explicitly as texel-sized emitters
(one jittered shadow ray each, beyond :data:`EMITTER_NEAR_TEXELS`) and leaves them out of the
hemisphere: the one-gather argument above still holds, only the estimator changes. Their
residual emission L - rho E / pi (rho clamped) is returned, so a render of the reflectance
surfaces keeps the missed light as emission. On the lit room with one of its two lights
missed, every surface's median rho came within 1.5% of the truth.

**Halos.** Panorama pixels that straddle a light's edge carry light onto the surface around it
(the reprojection cannot split a pixel): on the lit room sample the ceiling texels within one
texel of a light held 13.6x their true radiance, and read as incoming light they biased every
wall's rho by -2..-5%. Surface within ``halo_margin`` of a light is therefore read at its mesh's
median radiance outside the halos, and its own rho is the mesh's median (flagged).

**Normals.** A texel's hemisphere is on the side of its geometric normal that faces the
centroid of ``viewpoints`` (the probe positions): the reprojected meshes are double-sided and
only the side the probes saw has measured radiance.

References
----------
Debevec, P. (1998). Rendering synthetic objects into real scenes: bridging traditional and
image-based graphics with global illumination and high dynamic range photography. SIGGRAPH.
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5 and the
conclusion (the set as a lit scene).
Pharr, M., Jakob, W., Humphreys, G. Physically Based Rendering, 3rd ed., 13.6 (cosine-weighted
hemisphere sampling, Malley's method).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..capture.colour import WORKING_SPACE, luminance_weights
from ..probe.latlong import world_to_latlong
from .light import AreaLight
from .reprojection.atlas import MeshAtlas
from .reprojection.caster import HIT_LIGHT, HIT_MESH, HIT_NONE, Caster

__all__ = ["SURFACE_MODES", "HALO_TEXELS", "light_distance", "ReflectanceTexture", "ReflectanceResult", "estimate_reflectance", "gather_irradiance",
           "cosine_directions", "texture_lookup",
           "HEMISPHERE_STRATA", "LIGHT_STRATA", "RAY_OFFSET", "TEXEL_CHUNK", "CONFIDENCE_CHANNELS"]

log = logging.getLogger(__name__)

#: What the spatial stage's mesh materials hold (``--surfaces``): the emitted radiance (today's
#: emissive surfaces), the estimated reflectance, or both (a USD variant set switching them).
SURFACE_MODES = ("emissive", "reflectance", "both")
#: Hemisphere directions per texel: HEMISPHERE_STRATA^2 (8^2 = 64: indirect light is smooth,
#: and the stratified estimate's noise at 64 rays is a few percent in a room, measured in
#: tests/spatial/test_reflectance.py).
HEMISPHERE_STRATA = 8
#: Points per light per texel: LIGHT_STRATA^2 (4^2 = 16 stratified shadow rays; the light's
#: solid angle is small, so its estimate converges much faster than the hemisphere's).
LIGHT_STRATA = 4
#: Ray origin offset along the normal (scene units): 1 mm, far above float32 rounding at room
#: scale (about 1e-7 m per metre) and far below any texel.
RAY_OFFSET = 1e-3
#: Halo margin of the spatial stage, in texels (``halo_margin`` = HALO_TEXELS x the texel size):
#: on the lit room (64-wide panoramas, 11.8 cm texels) the ceiling texels within one texel of a
#: light's edge held 13.6x the true radiance (pixels straddling the edge), those 1-2 texels away
#: 1.00x; with the margin the walls' median rho bias fell from -2..-5% to within 1.4%.
HALO_TEXELS = 1.0
#: Texels per Embree batch (about 64 x 2^10 = 65k hemisphere rays at a time).
TEXEL_CHUNK = 1 << 10
#: A texel whose first-pass rho exceeds this is an emitter the lights do not model (a practical
#: the extraction missed): the second pass samples it as a light. 1.5, not 1: the Monte Carlo
#: noise of white surfaces (rho near 1, a few percent) never reaches it, while a missed light
#: (rho of 10-100) always does.
EMITTER_RHO = 1.5
#: Emitting texels nearer than this many texels to a receiver stay in its hemisphere gather
#: (a texel-sized emitter sampled as a light next to its receiver is a 1/d^2 spike).
EMITTER_NEAR_TEXELS = 2.0
#: Most emitting texels sampled per receiver in the second pass (a uniform subset, reweighted):
#: 256 x TEXEL_CHUNK = 262k shadow rays per batch.
MAX_EMITTER_RAYS = 256
#: Channel names of :meth:`ReflectanceTexture.confidence` (alphabetical, as OpenEXR stores them).
CONFIDENCE_CHANNELS = ("flags", "irradiance", "irradiance_rel_std", "radiance_rel_std", "reflectance_rel_std")
#: flag bits of the confidence texture's ``flags`` channel
FLAG_ABOVE_ONE, FLAG_NEGATIVE, FLAG_UNLIT, FLAG_HIDDEN, FLAG_HALO = 1, 2, 4, 8, 16
#: A texel whose hemisphere rays meet a light more often than this is behind the light (the
#: ceiling under a panel): nobody sees it, its rho is not estimated (0, flagged FLAG_HIDDEN) and
#: it is not counted out of range.
HIDDEN_SHARE = 0.5


@dataclass(frozen=True, eq=False)
class ReflectanceTexture:
    """One mesh's estimated reflectance, in its atlas layout.

    ``reflectance`` (H, W, 3) float32 in [0, 1] (clamped); ``irradiance`` (H, W, 3) float32;
    ``irradiance_rel_std``, ``radiance_rel_std``, ``reflectance_rel_std`` (H, W) float32;
    ``flags`` (H, W) uint8 (FLAG_* bits); ``stats`` counts (texels, out of range by cause,
    median reflectance); ``emission`` (H, W, 3) float32 the residual emission L - rho E / pi of
    the texels above one or unlit (a light nobody modelled: kept as emission, so a render of the
    reflectance surfaces still sees it), 0 elsewhere.
    """

    name: str
    reflectance: NDArray[np.float32]
    irradiance: NDArray[np.float32]
    irradiance_rel_std: NDArray[np.float32]
    radiance_rel_std: NDArray[np.float32]
    reflectance_rel_std: NDArray[np.float32]
    flags: NDArray[np.uint8]
    stats: Mapping[str, Any] = field(default_factory=dict)
    emission: NDArray[np.float32] | None = None

    def confidence(self) -> NDArray[np.float32]:
        """(H, W, 5) in :data:`CONFIDENCE_CHANNELS` order."""
        lum = self.irradiance.mean(axis=-1)
        return np.stack([self.flags.astype(np.float32), lum, self.irradiance_rel_std, self.radiance_rel_std,
                         self.reflectance_rel_std], axis=-1).astype(np.float32)


@dataclass(frozen=True)
class ReflectanceResult:
    """Every mesh's :class:`ReflectanceTexture` and the totals (``stats``)."""

    textures: tuple[ReflectanceTexture, ...]
    stats: Mapping[str, Any]


def _frame(n: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tangents (t, b) completing unit normals n (N, 3) to orthonormal frames (Duff et al. 2017)."""
    s = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (s + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1 + s * n[:, 0] ** 2 * a, s * b, -s * n[:, 0]], axis=1)
    bt = np.stack([b, s + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bt


def _strata(k: int, n: int, rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(n, k*k) jittered stratified points in the unit square (u, v)."""
    i = np.arange(k * k)
    u = (i % k + rng.random((n, k * k))) / k
    v = (i // k + rng.random((n, k * k))) / k
    return u, v


def cosine_directions(normals: ArrayLike, k: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """(N, k*k, 3) cosine-weighted unit directions about unit ``normals`` (N, 3): Malley's method
    on a jittered k x k grid of the unit square (:func:`_strata`), turned into each normal's frame
    (:func:`_frame`). The hemisphere gather's directions (:func:`gather_irradiance`); with pdf
    cos / pi, the irradiance of radiance L_i along them is pi mean(L_i)."""
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    u, v = _strata(k, len(n), rng)
    r, phi = np.sqrt(u), 2 * np.pi * v
    lx, ly, lz = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - u))
    t, b = _frame(n)
    return lx[..., None] * t[:, None] + ly[..., None] * b[:, None] + lz[..., None] * n[:, None]


def _concentric(u: NDArray, v: NDArray) -> tuple[NDArray, NDArray]:
    """Shirley-Chiu concentric map of the unit square onto the unit disk."""
    a, b = 2 * u - 1, 2 * v - 1
    big = np.abs(a) > np.abs(b)
    r = np.where(big, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(big, np.pi / 4 * b / np.where(a == 0, 1, a), np.pi / 2 - np.pi / 4 * a / np.where(b == 0, 1, b))
    return r * np.cos(phi), r * np.sin(phi)


def texture_lookup(atlases: Sequence[MeshAtlas], radiance: Sequence[NDArray], target: NDArray, tri: NDArray,
                    bary: NDArray) -> NDArray[np.float64]:
    """Radiance (N, 3) of the nearest texel at mesh hits (target mesh, triangle, barycentrics)."""
    out = np.zeros((len(target), radiance[0].shape[-1] if len(radiance) else 3))
    for m in np.unique(target):
        sel = np.nonzero(target == m)[0]
        a, tex = atlases[int(m)], radiance[int(m)]
        f = a.faces[tri[sel]]
        b = bary[sel].astype(np.float64)
        uv = ((1 - b[:, 0] - b[:, 1])[:, None] * a.uv[f[:, 0]] + b[:, 0:1] * a.uv[f[:, 1]]
              + b[:, 1:2] * a.uv[f[:, 2]])
        x = np.clip((uv[:, 0] * a.width).astype(np.int64), 0, a.width - 1)
        y = np.clip((uv[:, 1] * a.height).astype(np.int64), 0, a.height - 1)
        out[sel] = tex[y, x]
    return out


def _far_field_lookup(far_field: NDArray | None, mask: NDArray | None, dirs: NDArray) -> NDArray[np.float64]:
    if far_field is None or not len(dirs):
        return np.zeros((len(dirs), 3))
    h, w = far_field.shape[:2]
    u, v = world_to_latlong(dirs)
    x = np.clip((np.asarray(u) * w).astype(np.int64), 0, w - 1)
    y = np.clip((np.asarray(v) * h).astype(np.int64), 0, h - 1)
    val = far_field[y, x].astype(np.float64)
    if mask is not None:
        val = val * mask[y, x][:, None]
    return val


def light_distance(lights: Sequence[AreaLight], points: ArrayLike) -> NDArray[np.float64]:
    """Distance (N,) from each point to the nearest light's shape (rect, disk or sphere); inf
    without lights."""
    x = np.asarray(points, np.float64).reshape(-1, 3)
    best = np.full(len(x), np.inf)
    for light in lights:
        m = np.asarray(light.world_from_light, np.float64)
        if light.shape == "sphere":
            d = np.maximum(np.linalg.norm(x - m[:3, 3], axis=1) - light.radius, 0.0)
        else:
            loc = (x - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
            if light.shape == "rect":
                plane = np.hypot(np.maximum(np.abs(loc[:, 0]) - 0.5 * light.width, 0.0),
                                 np.maximum(np.abs(loc[:, 1]) - 0.5 * light.height, 0.0))
            else:
                plane = np.maximum(np.hypot(loc[:, 0], loc[:, 1]) - light.radius, 0.0)
            d = np.hypot(plane, loc[:, 2])
        best = np.minimum(best, d)
    return best


def _light_points(light: AreaLight, u: NDArray, v: NDArray) -> tuple[NDArray, NDArray]:
    """World points (N, M, 3) on a light and their emitting normals (N, M, 3)."""
    m = np.asarray(light.world_from_light, np.float64)
    if light.shape == "rect":
        local = np.stack([(u - 0.5) * light.width, (v - 0.5) * light.height, np.zeros_like(u)], axis=-1)
    elif light.shape == "disk":
        x, y = _concentric(u, v)
        local = np.stack([x * light.radius, y * light.radius, np.zeros_like(u)], axis=-1)
    else:
        z = 1 - 2 * u
        r = np.sqrt(np.maximum(0.0, 1 - z * z))
        local = light.radius * np.stack([r * np.cos(2 * np.pi * v), r * np.sin(2 * np.pi * v), z], axis=-1)
        pts = m[:3, 3] + local
        return pts, local / max(light.radius, 1e-300)
    pts = local @ m[:3, :3].T + m[:3, 3]
    return pts, np.broadcast_to(light.emission_direction, pts.shape)


def _direct(caster: Caster, x: NDArray, n: NDArray, lights: Sequence[AreaLight], k: int,
            rng: np.random.Generator) -> tuple[NDArray, NDArray]:
    """E_direct (N, 3) and its variance (N,) in luminance-free mean-channel units."""
    e = np.zeros((len(x), 3))
    var = np.zeros(len(x))
    for light in lights:
        if light.radiance is None:
            continue
        rad = np.maximum(np.asarray(light.radiance, np.float64).reshape(3), 0.0)
        u, v = _strata(k, len(x), rng)
        p, nl = _light_points(light, u, v)
        d = p - x[:, None, :]
        dist = np.linalg.norm(d, axis=-1)
        w = d / np.maximum(dist, 1e-300)[..., None]
        cos_x = np.einsum("nmi,ni->nm", w, n)
        cos_l = -np.einsum("nmi,nmi->nm", w, nl)
        ok = (cos_x > 0) & (cos_l > 0) & (dist > RAY_OFFSET)
        o = np.repeat(x + RAY_OFFSET * n, k * k, axis=0)
        hits = caster.cast(o, w.reshape(-1, 3))
        blocked = (hits.kind == HIT_MESH) & (hits.distance < dist.reshape(-1) - 2 * RAY_OFFSET)
        ok &= ~blocked.reshape(ok.shape)
        g = np.where(ok, cos_x * cos_l / np.maximum(dist, 1e-300) ** 2, 0.0) * light.area
        e += g.mean(axis=1)[:, None] * rad
        var += g.var(axis=1) / (k * k) * float(rad.mean()) ** 2
    return e, var


def _indirect(caster: Caster, x: NDArray, n: NDArray, atlases: Sequence[MeshAtlas], radiance: Sequence[NDArray],
              far_field: NDArray | None, mask: NDArray | None, k: int, rng: np.random.Generator,
              lights: Sequence[AreaLight] = (), halo_margin: float = 0.0,
              halo_fill: NDArray | None = None,
              emitters: Mapping[str, Any] | None = None) -> tuple[NDArray, NDArray, NDArray]:
    """E_indirect (N, 3) from the measured radiance of the meshes and the far field, its
    variance, and the share of rays that met a light; mesh hits within ``halo_margin`` of a
    light read ``halo_fill[mesh]`` instead of the texture."""
    d = cosine_directions(n, k, rng).reshape(-1, 3)
    o = np.repeat(x + RAY_OFFSET * n, k * k, axis=0)
    hits = caster.cast(o, d)
    li = np.zeros((len(d), 3))
    on = hits.kind == HIT_MESH
    li[on] = texture_lookup(atlases, radiance, hits.target[on], hits.tri[on], hits.bary[on])
    if emitters is not None:   # emitting texels beyond the near field are sampled as lights instead
        hit = np.nonzero(on)[0]
        em = texture_lookup(atlases, emitters["masks"], hits.target[hit], hits.tri[hit], hits.bary[hit])[:, 0] > 0
        li[hit[em & (hits.distance[hit] > emitters["near"])]] = 0.0
    if halo_margin > 0 and lights and halo_fill is not None:
        hit = np.nonzero(on)[0]
        p = o[hit] + hits.distance[hit, None].astype(np.float64) * d[hit]
        near = light_distance(lights, p) < halo_margin
        li[hit[near]] = halo_fill[hits.target[hit[near]]]
    esc = hits.kind == HIT_NONE
    li[esc] = _far_field_lookup(far_field, mask, d[esc])
    li = li.reshape(len(x), k * k, 3)
    e = np.pi * li.mean(axis=1)
    var = np.pi ** 2 * li.mean(axis=2).var(axis=1) / (k * k)
    behind = (hits.kind == HIT_LIGHT).reshape(len(x), k * k).mean(axis=1)
    return e, var, behind


def _texel_emitters(caster: Caster, x: NDArray, n: NDArray, emitters: Mapping[str, Any],
                    rng: np.random.Generator) -> tuple[NDArray, NDArray]:
    """E (N, 3) from emitting texels (points, normals, radiance, area) beyond ``near``, one shadow
    ray each to a jittered point of the texel (at most MAX_EMITTER_RAYS emitters per point, a
    uniform subset, reweighted), and its variance. Nearer emitters stay in the hemisphere."""
    ep, en, er, ea = (emitters[k] for k in ("points", "normals", "radiance", "area"))
    m = len(ep)
    pick = np.arange(m) if m <= MAX_EMITTER_RAYS else rng.choice(m, MAX_EMITTER_RAYS, replace=False)
    scale = m / len(pick)
    t, b = _frame(en[pick])
    side = np.sqrt(ea[pick])[None, :, None]
    ju, jv = rng.random((len(x), len(pick), 1)) - 0.5, rng.random((len(x), len(pick), 1)) - 0.5
    d = ep[pick][None] + side * (ju * t[None] + jv * b[None]) - x[:, None]
    dist = np.linalg.norm(d, axis=-1)
    w = d / np.maximum(dist, 1e-300)[..., None]
    cos_x = np.einsum("nmi,ni->nm", w, n)
    cos_e = -np.einsum("nmi,mi->nm", w, en[pick])
    ok = (cos_x > 0) & (cos_e > 0) & (dist > emitters["near"])
    hits = caster.cast(np.repeat(x + RAY_OFFSET * n, len(pick), axis=0), w.reshape(-1, 3))
    ok &= ~((hits.kind == HIT_MESH) & (hits.distance < dist.reshape(-1) - 2 * RAY_OFFSET - 1e-3)).reshape(ok.shape)
    g = np.where(ok, cos_x * cos_e / np.maximum(dist, 1e-300) ** 2, 0.0) * ea[pick][None] * scale
    e = g @ er[pick]
    var = (g * er[pick].mean(axis=1)[None]).var(axis=1) * len(pick)
    return e, var


def gather_irradiance(caster: Caster, points: ArrayLike, normals: ArrayLike, atlases: Sequence[MeshAtlas],
                      radiance: Sequence[NDArray], lights: Sequence[AreaLight], *,
                      far_field: NDArray | None = None, far_field_mask: NDArray | None = None,
                      hemisphere: int = HEMISPHERE_STRATA, light_samples: int = LIGHT_STRATA,
                      rng: np.random.Generator | None = None, halo_margin: float = 0.0,
                      halo_fill: NDArray | None = None, emitters: Mapping[str, Any] | None = None
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Irradiance (N, 3) float64 at points with unit normals, its variance (N,) (channel mean)
    and the share of hemisphere rays that met a light (N,) (1 for a texel behind a light).

    ``caster`` holds the atlases' meshes and ``lights`` (in that order); ``radiance`` is each
    atlas's (H, W, 3) texture; ``halo_margin`` and ``halo_fill`` (M, 3) as in
    :func:`estimate_reflectance`; ``emitters`` (``points``, ``normals``, ``radiance``, ``area``)
    texels sampled as lights (their texels should read 0 in ``radiance``). See the module notes.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    x = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    e_d, v_d = _direct(caster, x, n, lights, int(light_samples), rng)
    e_i, v_i, behind = _indirect(caster, x, n, atlases, radiance, far_field, far_field_mask, int(hemisphere), rng,
                                 lights, halo_margin, halo_fill, emitters)
    if emitters is not None and len(emitters["points"]):
        e_t, v_t = _texel_emitters(caster, x, n, emitters, rng)
        e_d, v_d = e_d + e_t, v_d + v_t
    return e_d + e_i, v_d + v_i, behind


def _oriented(x: NDArray, n: NDArray, viewpoints: NDArray | None) -> tuple[NDArray, NDArray]:
    """Normals facing the viewpoints' centroid, and the texel points moved RAY_OFFSET towards
    it along the surface (a texel centre on a mesh's edge would start rays outside the room)."""
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    if viewpoints is None or not len(viewpoints):
        return x, n
    c = np.asarray(viewpoints, np.float64).reshape(-1, 3).mean(axis=0)
    s = np.where(np.einsum("ij,ij->i", n, c - x) < 0, -1.0, 1.0)
    n = n * s[:, None]
    tang = (c - x) - np.einsum("ij,ij->i", c - x, n)[:, None] * n
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-300)
    return x + RAY_OFFSET * tang, n


def _mesh_reflectance(atlas: MeshAtlas, rad: NDArray, var_l: NDArray | None, count: NDArray | None,
                      e: NDArray, var_e: NDArray, behind: NDArray, halo: NDArray, idx: tuple[NDArray, NDArray],
                      luminance: NDArray) -> ReflectanceTexture:
    """rho = pi L / E on one atlas's chart texels, clamped and flagged (halo texels: the mesh's
    median in-range rho)."""
    h, w = atlas.height, atlas.width
    L = rad[idx].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(e > 0, np.pi * L / e, 0.0)
    e_lum = e @ luminance
    l_lum = L @ luminance
    hidden = behind > HIDDEN_SHARE
    halo = halo & ~hidden
    rho[hidden] = 0.0
    unlit = (e_lum <= 0) & (l_lum > 0) & ~hidden & ~halo
    above = np.any(rho > 1, axis=1) & ~halo
    neg = np.any(rho < 0, axis=1) & ~halo
    good = ~(hidden | halo | unlit | above | neg)
    rho[halo] = np.median(rho[good], axis=0) if good.any() else 0.0
    flags = np.zeros((h, w), np.uint8)
    flags[idx] = (above * FLAG_ABOVE_ONE + neg * FLAG_NEGATIVE + unlit * FLAG_UNLIT
                  + hidden * FLAG_HIDDEN + halo * FLAG_HALO).astype(np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        e_rel = np.where(e_lum > 0, np.sqrt(var_e) / e_lum, np.inf)
        l_var = var_l[idx] / np.maximum(count[idx], 1) if var_l is not None and count is not None else 0.0
        l_rel = np.where(l_lum > 0, np.sqrt(l_var) / l_lum, 0.0) if var_l is not None else np.zeros(len(L))
    out = {k: np.zeros((h, w), np.float32) for k in ("e_rel", "l_rel", "r_rel")}
    out["e_rel"][idx], out["l_rel"][idx] = e_rel, l_rel
    out["r_rel"][idx] = np.sqrt(e_rel ** 2 + l_rel ** 2)
    refl = np.zeros((h, w, 3), np.float32)
    refl[idx] = np.clip(rho, 0.0, 1.0)
    irr = np.zeros((h, w, 3), np.float32)
    irr[idx] = e
    emit = np.zeros((h, w, 3), np.float32)
    residual = (above | unlit)[:, None] * np.maximum(L - np.clip(rho, 0.0, 1.0) * e / np.pi, 0.0)
    emit[idx] = residual
    n = len(L)
    stats = {"texels": int(n), "above_one": int(above.sum()), "negative": int(neg.sum()), "unlit": int(unlit.sum()),
             "hidden": int(hidden.sum()), "halo": int(halo.sum()), "out_of_range": int((above | neg | unlit).sum()),
             "median_reflectance": np.median(np.clip(rho, 0, 1), axis=0).tolist() if n else [0.0, 0.0, 0.0],
             "median_irradiance_rel_std": float(np.median(e_rel[np.isfinite(e_rel)])) if np.isfinite(e_rel).any()
             else 0.0}
    stats["residual_emission_share"] = float((residual @ luminance).sum() / max(float(l_lum.sum()), 1e-300))
    return ReflectanceTexture(atlas.name, refl, irr, out["e_rel"], out["l_rel"], out["r_rel"], flags, stats, emit)


def estimate_reflectance(atlases: Sequence[MeshAtlas], radiance: Sequence[ArrayLike], lights: Sequence[AreaLight], *,
                         variance: Sequence[ArrayLike | None] | None = None,
                         count: Sequence[ArrayLike | None] | None = None,
                         far_field: ArrayLike | None = None, far_field_mask: ArrayLike | None = None,
                         viewpoints: ArrayLike | None = None, hemisphere: int = HEMISPHERE_STRATA,
                         light_samples: int = LIGHT_STRATA, seed: int = 0, halo_margin: float = 0.0,
                         luminance: ArrayLike | None = None) -> ReflectanceResult:
    """Per-texel diffuse reflectance rho = pi L / E of every atlas (see the module notes).

    Parameters
    ----------
    atlases : sequence of MeshAtlas
        The reconstructed, UV-atlased meshes.
    radiance : sequence of (H, W, 3) arrays
        Each atlas's outgoing radiance texture L (nits), e.g. ``SurfaceTexture.radiance``.
    lights : sequence of AreaLight
        The extracted lights (their ``radiance``; a light without one is skipped).
    variance, count : sequences of (H, W) arrays, optional
        Per-texel luminance variance of L's inlier samples and their count (L's confidence).
    far_field, far_field_mask : (h, w, 3) and (h, w) arrays, optional
        The far-field dome (world lat-long, nits) and where it can be seen (others: 0).
    viewpoints : (P, 3), optional
        Probe positions: each texel's hemisphere faces their centroid (module notes).
    hemisphere, light_samples : int
        Strata per axis of the hemisphere and of each light's area.
    seed : int
        Seeds ``default_rng([seed, mesh index, chunk])``.
    halo_margin : float
        Surface within this distance of a light (scene units) is its halo: panorama pixels that
        straddle the light's edge put light on the texels around it (module notes). Rays that
        meet it read the mesh's median radiance outside the halos; its own texels get the mesh's
        median rho (flagged FLAG_HALO, not counted out of range). 0: no halo handling.
    luminance : (3,), optional
        Luminance weights (default the working space's).

    Returns
    -------
    ReflectanceResult
        Textures in the atlases' layout; ``stats``: texels, out-of-range counts (above one,
        negative, unlit), hidden and halo texels, per mesh and in total.

    Raises
    ------
    ValueError
        Radiance textures that do not match their atlas, or no atlas.
    """
    if not atlases:
        raise ValueError("estimate_reflectance: no atlas given")
    lum = np.asarray(luminance if luminance is not None else luminance_weights(WORKING_SPACE), np.float64)
    rads = [np.asarray(r, np.float32) for r in radiance]
    for a, r in zip(atlases, rads, strict=True):
        if r.shape != (a.height, a.width, 3):
            raise ValueError(f"mesh {a.name}: radiance texture {r.shape} does not match its {a.height}x{a.width} atlas")
    kw = {"far_field": None if far_field is None else np.asarray(far_field, np.float32),
          "far_field_mask": None if far_field_mask is None else np.asarray(far_field_mask, np.float32),
          "hemisphere": hemisphere, "light_samples": light_samples, "halo_margin": float(halo_margin)}
    vp = None if viewpoints is None else np.asarray(viewpoints, np.float64)
    halos = [light_distance(lights, a.texel_world[a.chart]) < halo_margin for a in atlases]
    kw["halo_fill"] = np.stack([np.median(r[a.chart][~hl], axis=0) if (~hl).any() else np.zeros(3)
                                for a, r, hl in zip(atlases, rads, halos)]).astype(np.float64)
    var_l = [None if variance is None or variance[i] is None else np.asarray(variance[i], np.float64)
             for i in range(len(atlases))]
    cnt = [None if count is None or count[i] is None else np.asarray(count[i], np.float64)
           for i in range(len(atlases))]
    normals = [_oriented(a.texel_world[a.chart].astype(np.float64), a.texel_normal[a.chart].astype(np.float64), vp)
               for a in atlases]
    job = _Pass(Caster(atlases, lights), atlases, rads, lights, normals, var_l, cnt, halos, lum, int(seed), kw)
    textures = job.run(None)
    emitters = _emitter_texels(atlases, rads, textures, normals)
    if len(emitters["points"]):   # the second pass: unmodelled emitters sampled as lights
        textures = job.run(emitters)
    return _result(textures, lights, hemisphere, light_samples, len(emitters["points"]))


@dataclass(frozen=True)
class _Pass:
    """One gather over every atlas (the inputs of :func:`estimate_reflectance`, prepared)."""

    caster: Caster
    atlases: Sequence[MeshAtlas]
    rads: Sequence[NDArray]
    lights: Sequence[AreaLight]
    normals: Sequence[tuple[NDArray, NDArray]]
    var_l: Sequence[NDArray | None]
    cnt: Sequence[NDArray | None]
    halos: Sequence[NDArray]
    lum: NDArray
    seed: int
    kw: Mapping[str, Any]

    def run(self, emitters: Mapping[str, Any] | None) -> list[ReflectanceTexture]:
        textures = []
        for mi, a in enumerate(self.atlases):
            x, n = self.normals[mi]
            e, var_e, behind = np.zeros((len(x), 3)), np.zeros(len(x)), np.zeros(len(x))
            for ci, s in enumerate(range(0, len(x), TEXEL_CHUNK)):
                sl = slice(s, s + TEXEL_CHUNK)
                e[sl], var_e[sl], behind[sl] = gather_irradiance(
                    self.caster, x[sl], n[sl], self.atlases, self.rads, self.lights,
                    rng=np.random.default_rng([self.seed, mi, ci]), emitters=emitters, **self.kw)
            textures.append(_mesh_reflectance(a, self.rads[mi], self.var_l[mi], self.cnt[mi], e, var_e, behind,
                                              self.halos[mi], np.nonzero(a.chart), self.lum))
        return textures


def _emitter_texels(atlases: Sequence[MeshAtlas], rads: Sequence[NDArray], textures: Sequence[ReflectanceTexture],
                    normals: Sequence[tuple[NDArray, NDArray]]) -> dict[str, Any]:
    """Texels that emit (rho above EMITTER_RHO, or unlit, in the first pass): points, normals,
    radiance, area, a (H, W, 1) mask per atlas (the hemisphere must not count them twice) and
    the near-field distance within which the hemisphere keeps them."""
    pts, nrm, rad, area, masks = [], [], [], [], []
    for a, r, t, (x, n) in zip(atlases, rads, textures, normals):
        L, e = r[a.chart].astype(np.float64).mean(axis=1), t.irradiance[a.chart].astype(np.float64).mean(axis=1)
        em = (L > 0) & (np.pi * L > EMITTER_RHO * e) & ((t.flags[a.chart] & (FLAG_HIDDEN | FLAG_HALO)) == 0)
        pts.append(x[em])
        nrm.append(n[em])
        rad.append(r[a.chart][em].astype(np.float64))
        area.append(np.full(int(em.sum()), a.texel_size ** 2))
        z = np.zeros((a.height, a.width, 1), np.float32)
        rows, cols = np.nonzero(a.chart)
        z[rows[em], cols[em]] = 1.0
        masks.append(z)
    return {"points": np.concatenate(pts), "normals": np.concatenate(nrm), "radiance": np.concatenate(rad),
            "area": np.concatenate(area), "masks": masks,
            "near": EMITTER_NEAR_TEXELS * max(a.texel_size for a in atlases)}


def _result(textures: Sequence[ReflectanceTexture], lights: Sequence[AreaLight], hemisphere: int,
            light_samples: int, emitter_texels: int = 0) -> ReflectanceResult:
    totals = {k: int(sum(t.stats[k] for t in textures)) for k in ("texels", "above_one", "negative", "unlit",
                                                                 "hidden", "halo", "out_of_range")}
    if totals["out_of_range"]:
        log.warning("reflectance: %d of %d texels out of [0, 1] (above one %d, negative %d, unlit %d): an "
                    "unmodelled light or a wrong surface; clamped and flagged", totals["out_of_range"],
                    totals["texels"], totals["above_one"], totals["negative"], totals["unlit"])
    stats = {**totals, "meshes": {t.name: dict(t.stats) for t in textures}, "hemisphere_rays": hemisphere ** 2,
             "light_samples": light_samples ** 2, "lights": len(lights), "emitter_texels": int(emitter_texels),
             "passes": 2 if emitter_texels else 1}
    return ReflectanceResult(tuple(textures), stats)
