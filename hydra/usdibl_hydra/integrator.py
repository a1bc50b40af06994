"""Wavefront unidirectional path tracer (numpy + Embree).

One call traces a batch of paths bounce by bounce: every bounce intersects
all live rays at once, adds the emission they pick up (area lights crossed,
environment when they escape, emissive surfaces hit), does next-event
estimation towards every light (one sample per light, shadow ray through
Embree), samples the BSDF and applies Russian roulette, then compacts the
live set.

Estimator
---------
Light samples and BSDF samples are combined with the power heuristic
(beta = 2); delta lights (point, angle-0 distant) get weight 1 and camera /
probe rays (depth 0) count emission with weight 1.  Emissive UsdPreviewSurface
geometry is only found by BSDF rays (weight 1).  ``max_depth`` follows
pbrt-v4: emission found at the vertex reached after ``max_depth`` bounces is
still counted, no further NEE or scattering happens there (``max_depth=1`` is
direct lighting).  Russian roulette starts after 3 bounces with survival
probability ``min(1, max(beta))``.

References
----------
.. [1] pbrt-v4, sec. 13.4 (path tracer with MIS, ``PathIntegrator``), 13.4.1
   (power heuristic), 14.1 (wavefront rendering).
.. [2] E. Veach, "Robust Monte Carlo Methods for Light Transport
   Simulation", PhD thesis, Stanford, 1997, ch. 9.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .bsdf import SurfaceParams, eval_bsdf, sample_bsdf
from .sampling import dot, from_local, normalize, orthonormal_basis, power_heuristic, to_local
from .scene import Hit, Scene

__all__ = ["trace_paths", "RR_START_DEPTH"]

RR_START_DEPTH = 3


class _ShadingFrame(NamedTuple):
    """World-frame shading frame of a batch of hits (all ``(M, 3)``)."""

    wo_local: np.ndarray  #: outgoing direction in the (tangent, bitangent, ns) frame
    ng: np.ndarray  #: geometric normal, on the side ``wo`` leaves from
    ns: np.ndarray  #: shading normal, on the side of ``ng``
    tangent: np.ndarray
    bitangent: np.ndarray
    p_offset: np.ndarray  #: hit point moved ``eps`` along ``ng`` (shadow / next ray origin)


def _white_params(n: int) -> SurfaceParams:
    return SurfaceParams(kd=np.ones((n, 3)), f0=np.zeros((n, 3)), f90=np.zeros((n, 3)),
                         alpha=np.ones(n), emission=np.zeros((n, 3)))


def _start_rays(o: np.ndarray | None, d: np.ndarray | None, start_points: np.ndarray | None,
                start_normals: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """World-frame ray origins and unit directions of the first vertex of every path.

    With ``start_points`` the paths start at a virtual receiver: origins are the points and
    directions point into the receiver (``-normal``), so ``wo`` is the normal.
    """
    if start_points is not None:
        return (np.asarray(start_points, dtype=np.float64),
                -normalize(np.asarray(start_normals, dtype=np.float64)))
    return np.asarray(o, dtype=np.float64), normalize(np.asarray(d, dtype=np.float64))


def _receiver_vertex(o: np.ndarray, start_normals: np.ndarray) -> tuple[Hit, SurfaceParams]:
    """The depth-0 vertex of irradiance paths: an albedo-1 Lambertian at the start points."""
    m = o.shape[0]
    hit = Hit(m)
    hit.valid[:] = True
    hit.p = o
    hit.ng = normalize(np.asarray(start_normals, dtype=np.float64))
    hit.ns = hit.ng
    hit.t = np.zeros(m)
    return hit, _white_params(m)


def _add_light_emission(scene_lights: tuple[list, list], hit: Hit, o: np.ndarray, d: np.ndarray,
                        idx: np.ndarray, beta: np.ndarray, prev_pdf: np.ndarray,
                        radiance: np.ndarray) -> None:
    """Add, in place, the emission of area lights crossed and of infinite lights escaped to.

    BSDF-sampled rays (``prev_pdf > 0``) weigh it with the power heuristic against the light
    sampling density; camera / probe rays count it with weight 1.
    """
    area_lights, infinite_lights = scene_lights
    mis_on = prev_pdf > 0.0
    for light in area_lights:
        li, pdf_l = light.emission_hit(o, d, hit.t)
        got = np.any(li > 0.0, axis=1)
        if np.any(got):
            w = np.where(mis_on, power_heuristic(prev_pdf, pdf_l), 1.0)
            radiance[idx[got]] += beta[got] * li[got] * w[got, None]
    escaped = ~hit.valid
    if np.any(escaped) and infinite_lights:
        de = d[escaped]
        for light in infinite_lights:
            li, pdf_l = light.emission_hit(o[escaped], de, np.full(de.shape[0], np.inf))
            w = np.where(mis_on[escaped], power_heuristic(prev_pdf[escaped], pdf_l), 1.0)
            radiance[idx[escaped]] += beta[escaped] * li * w[:, None]


def _shading_frame(hit: Hit, d: np.ndarray, eps: float) -> _ShadingFrame:
    """Local shading frame at the hits.

    ``ng`` is flipped to the side ``wo`` leaves from, ``ns`` to the side of ``ng`` (and replaced
    by ``ng`` where ``wo`` grazes it); ``p_offset`` is the hit moved ``eps`` along ``ng`` (the
    origin of shadow and continuation rays).
    """
    wo = -d
    ng = hit.ng * np.where(dot(hit.ng, wo) < 0.0, -1.0, 1.0)[:, None]
    ns = hit.ns * np.where(dot(hit.ns, ng) < 0.0, -1.0, 1.0)[:, None]
    ns = np.where((dot(ns, wo) <= 1e-6)[:, None], ng, ns)
    tb, bb = orthonormal_basis(ns)
    wo_l = to_local(wo, tb, bb, ns)
    p_off = hit.p + ng * eps
    return _ShadingFrame(wo_l, ng, ns, tb, bb, p_off)


def _next_event(scene: Scene, hit: Hit, params: SurfaceParams, frame: _ShadingFrame,
                idx: np.ndarray, beta: np.ndarray, rng: np.random.Generator,
                radiance: np.ndarray) -> None:
    """Next-event estimation, one light sample per light (in scene order), added in place.

    Non-delta lights are weighted with the power heuristic against the BSDF density; the
    shadow ray stops just short of the light sample (``dist (1 - 1e-6) - eps``).
    """
    wo_l, ng, ns, tb, bb, p_off = frame
    eps = scene.eps
    m = idx.size
    for light in scene.lights:
        u = rng.random((m, 3))
        wi, dist, li, pdf_l = light.sample_li(hit.p, u)
        ok = (pdf_l > 0.0) & np.any(li > 0.0, axis=1) & (dot(wi, ng) > 0.0) & (
            dot(wi, ns) > 0.0)
        if not np.any(ok):
            continue
        sel = np.nonzero(ok)[0]
        sub = params.take(sel)
        wi_l = to_local(wi[sel], tb[sel], bb[sel], ns[sel])
        f, pdf_b = eval_bsdf(sub, wo_l[sel], wi_l)
        if light.is_delta:
            w = np.ones(sel.size)
        else:
            w = power_heuristic(pdf_l[sel], pdf_b)
        contrib = beta[sel] * f * li[sel] * (wi_l[:, 2] * w / pdf_l[sel])[:, None]
        live = np.any(contrib > 0.0, axis=1)
        if not np.any(live):
            continue
        sel, contrib = sel[live], contrib[live]
        t_shadow = np.where(np.isfinite(dist[sel]), dist[sel] * (1.0 - 1e-6) - eps, np.inf)
        blocked = scene.occluded(p_off[sel], wi[sel], t_shadow)
        vis = ~blocked
        radiance[idx[sel[vis]]] += contrib[vis]


def _sample_continuation(params: SurfaceParams, frame: _ShadingFrame, beta: np.ndarray,
                         rng: np.random.Generator
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """BSDF-sample the next direction: ``(wi_world, new_beta, pdf, valid)``.

    Samples below the local or geometric horizon (or of zero density) get throughput 0.
    """
    wo_l, ng, ns, tb, bb, _ = frame
    u = rng.random((beta.shape[0], 3))
    wi_l, f, pdf = sample_bsdf(params, wo_l, u)
    wi = from_local(wi_l, tb, bb, ns)
    valid = (pdf > 0.0) & (wi_l[:, 2] > 0.0) & (dot(wi, ng) > 0.0)
    weight = np.where(valid[:, None], f * (wi_l[:, 2] / np.where(valid, pdf, 1.0))[:, None],
                      0.0)
    return wi, beta * weight, pdf, valid


def _russian_roulette(beta: np.ndarray, alive: np.ndarray, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Terminate paths with probability ``max(0, 1 - max(beta))``; survivors are reweighted."""
    bmax = np.max(beta, axis=1)
    q = np.maximum(0.0, 1.0 - bmax)
    survive = rng.random(beta.shape[0]) >= q
    beta = beta / np.where(q < 1.0, 1.0 - q, 1.0)[:, None]
    return beta, alive & survive


def trace_paths(scene: Scene, o: np.ndarray, d: np.ndarray, rng: np.random.Generator,
                max_depth: int = 5, start_points: np.ndarray | None = None,
                start_normals: np.ndarray | None = None) -> np.ndarray:
    """Radiance estimates for a batch of paths.

    Parameters
    ----------
    scene : Scene
    o, d : (N, 3)
        Ray origins and directions (ignored when ``start_points`` is given).
    rng : numpy.random.Generator
        The only source of randomness (deterministic per seed).
    max_depth : int
        Maximum number of scattering events.
    start_points, start_normals : (N, 3), optional
        Start the paths at a virtual albedo-1 Lambertian receiver at these
        points (outgoing radiance = irradiance / pi), used by
        :func:`usdibl_hydra.irradiance_at`.

    Returns
    -------
    (N, 3) float64 radiance.
    """
    synthetic = start_points is not None
    o, d = _start_rays(o, d, start_points, start_normals)
    n = o.shape[0]
    radiance = np.zeros((n, 3))
    idx = np.arange(n)
    beta = np.ones((n, 3))
    prev_pdf = np.zeros(n)  # 0: camera/probe ray, count emission with weight 1
    emitters = ([lt for lt in scene.lights if not lt.is_infinite and not lt.is_delta],
                [lt for lt in scene.lights if lt.is_infinite and not lt.is_delta])
    depth = 0
    while idx.size:
        # find the path vertex: the receiver itself, or the next surface hit
        if synthetic and depth == 0:
            hit, params = _receiver_vertex(o, start_normals)
        else:
            hit = scene.intersect(o, d)
            _add_light_emission(emitters, hit, o, d, idx, beta, prev_pdf, radiance)
            keep = hit.valid
            if not np.any(keep):
                break
            idx, beta, o, d = idx[keep], beta[keep], o[keep], d[keep]
            hit = hit.take(keep)
            params = scene.surface_params(hit)
            radiance[idx] += beta * params.emission
        if depth >= max_depth:
            break
        frame = _shading_frame(hit, d, scene.eps)
        _next_event(scene, hit, params, frame, idx, beta, rng, radiance)
        # continue the path: BSDF sample, then Russian roulette
        wi, beta, pdf, valid = _sample_continuation(params, frame, beta, rng)
        alive = valid & np.any(beta > 0.0, axis=1)
        depth += 1
        if depth > RR_START_DEPTH:
            beta, alive = _russian_roulette(beta, alive, rng)
        idx, beta = idx[alive], beta[alive]
        o, d = frame.p_offset[alive], normalize(wi[alive])
        prev_pdf = pdf[alive]
    return radiance
