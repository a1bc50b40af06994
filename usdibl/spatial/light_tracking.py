"""Per-light tracking over a probe video: each extracted light's intensity and colour per frame.

For every light (:class:`usdibl.spatial.light.AreaLight`) and every frame of a temporal capture
(lat-long frames in the probe's frame, ``world_from_probe`` per frame):

1. *Projection.* The candidate pixels are those within the light's bounding cone seen from the
   probe position (plus :data:`CONE_MARGIN_PX` pixels). Each candidate pixel is covered by
   :data:`SUBPIXELS` x :data:`SUBPIXELS` sub-pixel rays through the probe model (lat-long:
   :func:`usdibl.probe.latlong.latlong_to_world`, rotated to world); a pixel counts when every
   sub-ray hits the emitting side of the light's shape shrunk by :data:`EDGE_INSET` (so an
   extracted light a few centimetres off still sees only its own pixels, no ceiling).
2. *Occlusion.* With an ``occluded`` callable (rays against the reconstructed geometry, e.g.
   Embree) a pixel whose centre ray is blocked before the light is dropped. Without one the
   result says ``occlusion_tested = False``.
3. *Robust mean.* Per pixel the luminance ratio of the frame's radiance over the light's static
   radiance (its texture at the hit points where it has one, else its mean radiance); pixels
   further than :data:`ROBUST_MADS` scaled MADs from the median are rejected; over the rest the
   RGB sums (float64) give the ratio per channel: ``scale`` = its Rec.709 luminance ratio and
   ``colour`` = ratio / scale.
   A light too small in the frame for that (no :data:`MIN_PIXELS` pixels inside the inset
   shape before the occlusion test) is read from the pixels its whole shape covers at least :data:`MIN_COVERAGE`, each
   less the surround it blends in and compared with its coverage x the static radiance (flag
   ``partly-covered``; such a light gets no steady offset from those frames alone).
4. *Hidden frames.* A frame with fewer than :data:`MIN_PIXELS` covered pixels is not measured:
   its scale and colour are linearly interpolated between the nearest measured frames (held at
   the ends) and flagged. A light never seen keeps scale 1 and colour 1 and is flagged
   ``never-visible``.
5. *Model only what the scene requires.* A light whose scale and colour stay within
   :data:`VARY_TOLERANCE` (plus its noise) of their medians over the video gets ``varies =
   False``: the writer authors no time samples for it. When those medians themselves differ from
   the static model by more than the same bound (``steady_offset``), the writer authors the one
   value (no time samples).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from ..errors import CaptureError
from ..probe.latlong import latlong_to_world
from .light import AreaLight
from .light_extraction.texture import local_to_texel

__all__ = ["fill_unmeasured", "frame_pixel_dirs", "LightTrack", "TrackingResult", "track_lights_in_frames", "VARY_TOLERANCE", "EDGE_INSET",
           "SUBPIXELS", "MIN_PIXELS", "MIN_COVERAGE", "FRAME_MISMATCH_SCALE", "NOISE_SIGMAS",
           "OCCLUSION_MARGIN_M", "mesh_occluder", "ROBUST_MADS", "CONE_MARGIN_PX", "REC709_LUMA"]

#: A light varies when its scale or a colour-ratio channel leaves its median over the video by
#: more than this (relative). 1 %: the issue's tolerance example, a third of its 3 % tracking
#: target, and about 0.014 stop, below what a TD would see in a render.
VARY_TOLERANCE = 0.01
#: Fraction of each half-extent (rect) or of the radius (disk, sphere) trimmed off the light's
#: shape before testing coverage: 0.15 keeps a pixel only where a light misplaced by 15 % of
#: its half-size (a few centimetres for a 0.3-1 m panel) still covers it.
EDGE_INSET = 0.15
#: Sub-pixel rays per axis that must all hit the (inset) light for a pixel to count.
SUBPIXELS = 3
#: Covered pixels below which a frame does not measure the light (2: one pixel is one noisy
#: sample, and a single pixel cannot be told from a hot wall texel by the robust mean).
MIN_PIXELS = 2
#: Pixels whose luminance ratio lies further than this many scaled MADs (1.4826 MAD = sigma for
#: Gaussian noise) from the median are rejected: 3 sigma keeps 99.7 % of Gaussian pixels.
ROBUST_MADS = 3.0
#: A track varies only when its change exceeds the tolerance plus this many standard errors of
#: its per-frame measurement (the pixels' robust spread / sqrt(pixels), median over the frames):
#: 3 keeps a constant light measured on 4 noisy pixels (0.9 % per pixel) unsampled in 24
#: frames, where its largest deviation from the median reached 1.3 %.
NOISE_SIGMAS = 3.0
#: The colour ratio's channels are single-channel ratios (blue carries 7 % of the luminance):
#: their standard error is taken as this many times the luminance's.
COLOUR_NOISE_FACTOR = 2.0
#: Extra pixels around the light's bounding cone among which the candidates are searched.
CONE_MARGIN_PX = 2.0
#: A light too small in a frame for :data:`MIN_PIXELS` pixels inside its inset shape is measured
#: from the pixels its whole shape covers at least this much (share of the sub-pixel rays), each
#: corrected for the surround it blends in (the median of the candidate pixels it does not
#: cover) and divided by its coverage. The take's strip (1.2 x 0.3 m, 2 m off at 40 degrees
#: elevation), seated flat on its ceiling, covers no 64 x 32 frame pixel inside its inset
#: shape; tilted 12 degrees by the extraction it did. 0.5: a pixel at least half light, so the
#: surround's share (1 - c) / c times its radiance over the light's stays under 1 % for a
#: practical against its ceiling (0.5-2 % of its radiance).
MIN_COVERAGE = 0.5
#: Sub-pixel rays per axis that measure a partly covered pixel's coverage (8 x 8: the coverage to
#: 1.6 %, where SUBPIXELS' 3 x 3 quantise it to 11 %).
COVERAGE_SUBPIXELS = 8
#: When every light of the set stays under this fraction of its static radiance in every frame
#: the lights project where the probe sees nothing bright: the temporal capture is in another
#: world frame or units (:func:`usdibl.usd.light_tracks.track_lights` refuses it). 0.05: the sample
#: rooms' walls read 0.1-2 % of their practicals' radiance, and a take with every light off
#: throughout is no take to track.
FRAME_MISMATCH_SCALE = 0.05
#: A pixel counts as occluded only when the reconstructed geometry is hit this much (m) before the
#: light: 0.15 m is three times the spatial stage's default geometry tolerance (0.05 m), so the
#: fitted ceiling a light hangs from (found a few centimetres off, even behind the light) never
#: hides it.
OCCLUSION_MARGIN_M = 0.15
#: Rec.709 luminance weights (the working space's; the intensity scale is a luminance ratio).
REC709_LUMA = np.array([0.2126, 0.7152, 0.0722])

#: ``occluded(origins (N, 3), directions (N, 3) unit, distances (N,)) -> (N,) bool``: True where
#: the ray is blocked before the given distance.
Occluder = Callable[[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]], NDArray[np.bool_]]


@dataclass(frozen=True)
class LightTrack:
    """One light's measurement over the video.

    Attributes
    ----------
    name : str
    scale : (F,) float64
        Intensity scale per frame (luminance ratio to the static radiance).
    colour : (F, 3) float64
        Colour ratio per frame (per-channel ratio / scale).
    pixels : (F,) int
        Covered pixels that entered the robust mean.
    measured : (F,) bool
        False where the frame did not see the light (values interpolated).
    varies : bool
        Whether the change exceeds the tolerance (time samples needed).
    max_change : float
        Largest relative deviation of scale or colour from their medians.
    flags : tuple of str
        ``never-visible``, ``hidden-frames``, ``dark-throughout`` (seen, but under
        :data:`FRAME_MISMATCH_SCALE` of its static radiance in every frame: off for the whole
        take, or the take is in another world frame and the light projects onto a wall).
    noise : float
        Relative standard error of one frame's scale (median over the measured frames).
    """

    name: str
    scale: NDArray[np.float64]
    colour: NDArray[np.float64]
    pixels: NDArray[np.int64]
    measured: NDArray[np.bool_]
    varies: bool
    max_change: float
    flags: tuple[str, ...] = ()
    noise: float = 0.0
    #: a steady light whose level over the take differs from the static model's (the median
    #: scale or colour ratio off 1 by more than the bound): one value, no time samples
    steady_offset: bool = False
    steady_scale: float = 1.0
    steady_colour: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def hidden_frames(self) -> NDArray[np.int64]:
        """Indices of the frames whose values are interpolated."""
        return np.flatnonzero(~self.measured)


@dataclass(frozen=True)
class TrackingResult:
    """Every light's track, in the order of the lights given."""

    tracks: tuple[LightTrack, ...]
    frames: tuple[int, ...]
    tolerance: float
    occlusion_tested: bool
    decisions: dict = field(default_factory=dict)
    #: the far field over the take (:class:`usdibl.spatial.farfield_tracking.FarFieldTrack`), when tracked
    far_field: Any = None

    @property
    def varying(self) -> list[str]:
        """Names of the lights that need time samples."""
        return [t.name for t in self.tracks if t.varies]

    @property
    def frames_without_light(self) -> list[int]:
        """Frame numbers in which no light is seen (every track interpolated there); all of
        them when there is no light to see."""
        if not self.tracks:
            return []
        seen = np.any([t.measured for t in self.tracks], axis=0)
        return [int(self.frames[i]) for i in np.flatnonzero(~seen)]

    def as_dict(self) -> dict:
        """JSON-able summary (per light: flags, varies, change, hidden frames; frames that see
        no light; the far field's track)."""
        return {"frames": [int(f) for f in self.frames], "tolerance": self.tolerance,
                "occlusion_tested": self.occlusion_tested, "decisions": dict(self.decisions),
                "frames_without_light": self.frames_without_light,
                "far_field": None if self.far_field is None else self.far_field.as_dict(),
                "lights": {t.name: {"varies": t.varies, "max_change": t.max_change, "noise": t.noise,
                                    "flags": list(t.flags),
                                    "hidden_frames": [int(self.frames[i]) for i in t.hidden_frames],
                                    "scale_range": [float(t.scale.min()), float(t.scale.max())],
                                    "steady_offset": t.steady_offset, "steady_scale": t.steady_scale,
                                    "colour_range": [[float(c) for c in t.colour.min(axis=0)],
                                                     [float(c) for c in t.colour.max(axis=0)]]}
                           for t in self.tracks}}


def mesh_occluder(triangles: NDArray, margin: float = OCCLUSION_MARGIN_M) -> Occluder:
    """An :data:`Occluder` of world triangles (T, 3, 3) (Embree): blocked where a triangle is hit
    more than ``margin`` before the given distance."""
    from embreex import rtcore as rtc
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    tri = np.ascontiguousarray(np.asarray(triangles, np.float32).reshape(-1, 3, 3))
    if tri.shape[0] == 0:
        return lambda o, d, t: np.zeros(np.shape(t), bool)
    device = rtc.EmbreeDevice()
    scene = rtcs.EmbreeScene(device)
    TriangleMesh(scene, tri)

    def occluded(origins: NDArray, dirs: NDArray, dist: NDArray) -> NDArray[np.bool_]:
        o = np.ascontiguousarray(np.asarray(origins, np.float32).reshape(-1, 3))
        d = np.ascontiguousarray(np.asarray(dirs, np.float32).reshape(-1, 3))
        res = scene.run(o, d, output=1)
        hit = np.asarray(res["primID"]) >= 0
        tfar = np.where(hit, np.asarray(res["tfar"], np.float64), np.inf)
        return hit & (tfar < np.asarray(dist, np.float64) - margin)

    occluded.device = device  # the scene needs its device alive
    return occluded


# --------------------------------------------------------------------------------------------
# geometry of one light against rays


def _light_hits(light: AreaLight, o: NDArray[np.float64], d: NDArray[np.float64], inset: float
                ) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """(hit, distance, local xy) of rays from ``o`` (3,) along ``d`` (N, 3) on the emitting side.

    ``local xy`` (N, 2): the hit point in the light's local X / Y (m; sphere: zeros).
    """
    m = np.asarray(light.world_from_light, np.float64)
    c = m[:3, 3]
    n = d.shape[0]
    if light.shape == "sphere":
        r = light.radius * (1.0 - inset)
        oc = o - c
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        return (disc > 0) & (t > 0), t, np.zeros((n, 2))
    x, y, z = m[:3, 0], m[:3, 1], m[:3, 2]
    zn = z / np.linalg.norm(z)
    denom = d @ zn
    # the light emits along local -Z: a ray that sees its emitting side travels along +Z
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((c - o) @ zn) / denom
        p = o + t[:, None] * d - c
    lx, ly = p @ (x / (x @ x)), p @ (y / (y @ y))
    front = (denom > 0) & (t > 0)
    if light.shape == "rect":
        inside = (np.abs(lx) <= 0.5 * light.width * (1.0 - inset)) & (np.abs(ly) <= 0.5 * light.height * (1.0 - inset))
    else:
        inside = lx * lx + ly * ly <= (light.radius * (1.0 - inset)) ** 2
    xy = np.nan_to_num(np.stack([lx, ly], axis=1))
    return front & inside & np.isfinite(t), t, xy


def _bounding_radius(light: AreaLight) -> float:
    if light.shape == "rect":
        return 0.5 * math.hypot(light.width, light.height)
    return float(light.radius)


def _reference(light: AreaLight, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Static radiance (N, 3) at local hit points: the texture's texel there, or the mean."""
    tex = None if light.texture is None else np.asarray(light.texture, np.float64)
    if light.shape == "rect" and tex is not None and tex.ndim == 3 and tex.shape[0] * tex.shape[1] > 1:
        row, col = local_to_texel(xy[:, 0], xy[:, 1], tex.shape[0], tex.shape[1], light.width, light.height)
        return tex[row, col, :3]
    if light.radiance is not None:
        return np.broadcast_to(np.asarray(light.radiance, np.float64)[:3], (xy.shape[0], 3))
    if tex is not None and tex.size:
        return np.broadcast_to(tex.reshape(-1, tex.shape[-1])[:, :3].mean(axis=0), (xy.shape[0], 3))
    raise CaptureError(f"light {light.name}: no static radiance to track against")


# --------------------------------------------------------------------------------------------
# one light in one frame


def _candidates(light: AreaLight, origin: NDArray[np.float64], world_dirs: NDArray[np.float64],
                pixel_rad: float) -> NDArray[np.int64]:
    """Flat indices of the pixels inside the light's bounding cone (plus a margin)."""
    to = light.centre - origin
    dist = float(np.linalg.norm(to))
    r = _bounding_radius(light)
    if dist <= r:
        return np.arange(world_dirs.shape[0])
    half = math.asin(min(1.0, r / dist)) + CONE_MARGIN_PX * pixel_rad
    return np.flatnonzero(world_dirs @ (to / dist) >= math.cos(min(half, math.pi)))


def _subpixel_dirs(idx: NDArray[np.int64], width: int, height: int, rot: NDArray[np.float64],
                   n: int = SUBPIXELS) -> NDArray[np.float64]:
    """(N, n*n, 3) world directions of the sub-pixel rays of flat pixel indices ``idx``."""
    row, col = np.divmod(idx, width)
    k = (np.arange(n) + 0.5) / n
    u = (col[:, None, None] + k[None, None, :]) / width
    v = (row[:, None, None] + k[None, :, None]) / height
    u, v = np.broadcast_arrays(u, v)
    d = latlong_to_world(u, v).reshape(idx.size, -1, 3)
    return d @ rot.T


def _robust_ratio(pix: NDArray[np.float64], ref: NDArray[np.float64]) -> tuple[NDArray[np.float64], int]:
    """((scale, r, g, b colour ratio, relative standard error of scale) (5,), pixels kept) of
    frame radiance over static radiance.

    scale = Y(sum frame) / Y(sum static) over the kept pixels; colour = the per-channel ratio
    of the sums / scale (so Y(static x colour) = Y(static)).
    """
    ok = np.isfinite(pix).all(axis=1) & ((ref @ REC709_LUMA) > 0)
    pix, ref = pix[ok], ref[ok]
    if pix.shape[0] == 0:
        return np.ones(5), 0
    y = (pix @ REC709_LUMA) / (ref @ REC709_LUMA)
    med = float(np.median(y))
    mad = 1.4826 * float(np.median(np.abs(y - med)))
    keep = np.abs(y - med) <= max(ROBUST_MADS * mad, 1e-9 * max(abs(med), 1.0))
    num = pix[keep].sum(axis=0, dtype=np.float64)
    den = ref[keep].sum(axis=0, dtype=np.float64)
    scale = float(num @ REC709_LUMA) / float(den @ REC709_LUMA)
    ratio = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    colour = ratio / scale if scale > 0 else np.ones(3)
    n = int(keep.sum())
    sem = 1.4826 * float(np.median(np.abs(y[keep] - med))) / max(abs(med), 1e-12) / math.sqrt(max(n, 1))
    return np.concatenate([[scale], colour, [sem]]), n


def _measure(light: AreaLight, image: NDArray, world_from_probe: NDArray[np.float64], world_dirs: NDArray,
             occluded: Occluder | None) -> tuple[NDArray[np.float64], int, bool]:
    """((scale, colour RGB, standard error), pixels, read from partly covered pixels) of one light
    in one frame (pixels 0: not seen)."""
    h, w = image.shape[:2]
    rot, origin = world_from_probe[:3, :3], world_from_probe[:3, 3]
    cand = _candidates(light, origin, world_dirs, math.pi / h)
    if cand.size == 0:
        return np.ones(5), 0, False
    sub = _subpixel_dirs(cand, w, h, rot)
    hit, _, xy = _light_hits(light, origin, sub.reshape(-1, 3), EDGE_INSET)
    full = hit.reshape(cand.size, -1).all(axis=1)
    small = full.sum() < MIN_PIXELS   # too small in this frame (not hidden): read its partly covered pixels
    if occluded is not None and full.any():
        centre = world_dirs[cand[full]]
        h_c, t_c, _ = _light_hits(light, origin, centre, 0.0)
        blocked = np.asarray(occluded(np.broadcast_to(origin, centre.shape), centre, t_c), bool) | ~h_c
        full[np.flatnonzero(full)[blocked]] = False
    flat = np.asarray(image, np.float64).reshape(-1, image.shape[-1])
    if small:
        pix, ref = _partly_covered(light, flat, cand, _subpixel_dirs(cand, w, h, rot, COVERAGE_SUBPIXELS), origin,
                                   occluded)
    elif full.sum() < MIN_PIXELS:
        return np.ones(5), 0, False
    else:
        pix = flat[cand[full], :3]
        ref = _reference(light, xy.reshape(cand.size, -1, 2)[full].reshape(-1, 2)).reshape(int(full.sum()), -1, 3)
        ref = ref.mean(axis=1)
    if len(pix) < MIN_PIXELS:
        return np.ones(5), 0, False
    ratio, kept = _robust_ratio(pix, ref)
    return ratio, kept if kept >= MIN_PIXELS else 0, bool(small)


def _partly_covered(light: AreaLight, flat: NDArray[np.float64], cand: NDArray[np.int64], sub: NDArray,
                    origin: NDArray[np.float64], occluded: Occluder | None) -> tuple[NDArray, NDArray]:
    """(the light's share of each pixel (N, 3), the static model's (N, 3)) for the candidate pixels
    its whole shape covers at least :data:`MIN_COVERAGE`: each pixel less (1 - c) x the surround
    (the median of the candidates it does not cover), against c x the static radiance over the
    hits; c the share of sub-rays that hit.

    Both sides keep the coverage (a ratio of sums weighted by c), not each pixel divided by its c:
    the coverage carries the extracted shape's error (its edges a few centimetres off), and
    dividing by c amplified it on the pixels the light barely covers. On the 8 takes of the
    family (docs/tracking.md, seventh session) the worst track per take fell or stayed on every
    take (median 0.032 -> 0.029)."""
    hit, t, xy = _light_hits(light, origin, sub.reshape(-1, 3), 0.0)
    hit, t = hit.reshape(cand.size, -1), t.reshape(cand.size, -1)
    cov = hit.mean(axis=1)
    use = np.flatnonzero(cov >= MIN_COVERAGE)
    if use.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if occluded is not None:
        first = hit[use].argmax(axis=1)        # one sub-ray of the pixel that meets the light
        d = sub.reshape(cand.size, -1, 3)[use, first]
        use = use[~np.asarray(occluded(np.broadcast_to(origin, d.shape), d, t[use, first]), bool)]
        if use.size == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
    ring = cov == 0
    bg = np.median(flat[cand[ring], :3], axis=0) if ring.any() else np.zeros(3)
    pix = flat[cand[use], :3] - (1.0 - cov[use, None]) * bg
    ref = _reference(light, xy.reshape(cand.size, -1, 2)[use].reshape(-1, 2)).reshape(use.size, -1, 3)
    w = hit[use][..., None]
    return pix, (ref * w).sum(axis=1) / np.maximum(w.sum(axis=1), 1) * cov[use, None]


# --------------------------------------------------------------------------------------------
# every light over the video


def frame_pixel_dirs(img: NDArray, frame: int, cache: dict[tuple[int, int], NDArray[np.float64]]
                     ) -> NDArray[np.float64]:
    """Probe-frame directions (H*W, 3) of a lat-long frame's pixel centres, cached per size;
    :class:`CaptureError` naming the frame when it is not a lat-long (W = 2 H) RGB image."""
    h, w = img.shape[:2]
    if img.ndim != 3 or w != 2 * h:
        raise CaptureError(f"temporal frame {frame}: {img.shape} is not a lat-long (W = 2 H) RGB image")
    if (h, w) not in cache:
        row, col = np.divmod(np.arange(h * w), w)
        cache[(h, w)] = np.asarray(latlong_to_world((col + 0.5) / w, (row + 0.5) / h), np.float64)
    return cache[(h, w)]


def fill_unmeasured(values: NDArray[np.float64], measured: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Linear interpolation over the unmeasured frames (held at the ends); all hidden: unchanged."""
    if measured.all() or not measured.any():
        return values
    k = np.arange(values.shape[0], dtype=np.float64)
    out = values.copy()
    for c in range(values.shape[1]):
        out[~measured, c] = np.interp(k[~measured], k[measured], values[measured, c])
    return out


def _finish(name: str, ratio: NDArray[np.float64], pixels: NDArray[np.int64], tolerance: float,
            partial: NDArray[np.bool_] | None = None) -> LightTrack:
    """Scale, colour, interpolation, flags and the varies decision of one light (``partial``: the
    frames read from partly covered pixels)."""
    measured = pixels > 0
    partial = np.zeros_like(measured) if partial is None else np.asarray(partial, bool) & measured
    flags: list[str] = ["partly-covered"] if partial.any() else []
    if not measured.any():
        flags.append("never-visible")
        ratio = np.ones_like(ratio)
    elif not measured.all():
        flags.append("hidden-frames")
    if measured.any() and float(np.max(ratio[measured, 0])) < FRAME_MISMATCH_SCALE:
        flags.append("dark-throughout")  # off for the whole take, or projected where nothing is bright
    noise = float(np.median(ratio[measured, 4])) if measured.any() else 0.0
    ratio = fill_unmeasured(ratio, measured)
    scale, colour = ratio[:, 0].copy(), ratio[:, 1:4].copy()
    s_med = float(np.median(scale))
    s_change = float(np.max(np.abs(scale - s_med)) / max(abs(s_med), 1e-12)) if scale.size else 0.0
    c_med = np.median(colour, axis=0)
    c_change = float(np.max(np.abs(colour - c_med) / np.maximum(np.abs(c_med), 1e-12))) if colour.size else 0.0
    s_bound, c_bound = tolerance + NOISE_SIGMAS * noise, tolerance + NOISE_SIGMAS * COLOUR_NOISE_FACTOR * noise
    varies = bool((s_change > s_bound or c_change > c_bound) and measured.any())
    # steady at another level than the static model's (dimmed for the whole take, or the
    # extraction's radiance a few percent off): one value; a light dark throughout keeps its
    # static value (flagged: more likely misplaced than off)
    # (not from partly covered pixels alone: their level carries the extracted shape's error, the
    # take's accent read 11 % high from them while its changes stay right, the strip's within 1.3 %)
    offset = bool(not varies and measured.any() and "dark-throughout" not in flags and not partial[measured].all()
                  and (abs(s_med - 1.0) > s_bound or float(np.max(np.abs(c_med - 1.0))) > c_bound))
    return LightTrack(name=name, scale=scale, colour=colour, pixels=pixels, measured=measured,
                      varies=varies, max_change=max(s_change, c_change), flags=tuple(flags), noise=noise,
                      steady_offset=offset, steady_scale=s_med, steady_colour=tuple(float(c) for c in c_med))


def track_lights_in_frames(lights: Sequence[AreaLight], images: Sequence[NDArray], world_from_probe: NDArray,
                           frames: Sequence[int] | None = None, *, occluded: Occluder | None = None,
                           tolerance: float = VARY_TOLERANCE) -> TrackingResult:
    """Track every light's intensity scale and colour ratio through lat-long probe frames.

    Parameters
    ----------
    lights : sequence of AreaLight
        The static lights (their ``radiance`` or ``texture`` is the reference).
    images : sequence of (H, W, 3) arrays
        Lat-long frames (W = 2 H) in the probe's frame, linear radiance in the lights' units
        (any sequence: a lazy loader is read once per frame).
    world_from_probe : (F, 4, 4)
        Each frame's pose in the lights' world frame.
    frames : sequence of int, optional
        Frame numbers (default 0 .. F - 1), kept in the result.
    occluded : callable, optional
        Rays against the reconstructed geometry (:data:`Occluder`); None: not tested.
    tolerance : float
        Relative change below which a light gets no time samples.

    Returns
    -------
    TrackingResult

    Raises
    ------
    CaptureError
        Frames and poses disagree in count, a frame is not a lat-long (W = 2 H), or a light has
        no static radiance.
    """
    poses = np.asarray(world_from_probe, np.float64).reshape(-1, 4, 4)
    n = len(images)
    if poses.shape[0] != n:
        raise CaptureError(f"temporal capture: {n} probe frames but {poses.shape[0]} poses")
    frame_numbers = tuple(range(n)) if frames is None else tuple(int(f) for f in frames)
    ratios = np.ones((len(lights), n, 5))  # scale, colour RGB, standard error
    pixels = np.zeros((len(lights), n), np.int64)
    partial = np.zeros((len(lights), n), bool)
    dirs_cache: dict[tuple[int, int], NDArray[np.float64]] = {}
    for k in range(n):
        img = np.asarray(images[k])
        h, w = img.shape[:2]
        world_dirs = frame_pixel_dirs(img, frame_numbers[k], dirs_cache) @ poses[k, :3, :3].T
        for j, light in enumerate(lights):
            ratios[j, k], pixels[j, k], partial[j, k] = _measure(light, img, poses[k], world_dirs, occluded)
    tracks = tuple(_finish(l.name or f"Light_{j + 1}", ratios[j], pixels[j], tolerance, partial[j])
                   for j, l in enumerate(lights))
    return TrackingResult(tracks=tracks, frames=frame_numbers, tolerance=float(tolerance),
                          occlusion_tested=occluded is not None,
                          decisions={"edge_inset": EDGE_INSET, "subpixels": SUBPIXELS, "min_pixels": MIN_PIXELS,
                                     "min_coverage": MIN_COVERAGE,
                                     "robust_mads": ROBUST_MADS, "noise_sigmas": NOISE_SIGMAS,
                                     "occlusion_margin_m": OCCLUSION_MARGIN_M if occluded is not None else None})
