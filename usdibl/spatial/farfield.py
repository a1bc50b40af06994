"""The far field: a dome for the directions that leave the modelled room.

Unger et al. (2013, section 5): rendering traces rays from the shaded point into the recovered
model; where a ray leaves the model the far field answers. Here the far field is a lat-long
dome built from the radiance samples that hit nothing (they left through an opening, a
window), averaged per direction with the same robust means as the surface textures.

Nothing is counted twice: samples that hit the modelled geometry or a light never enter the
dome (they are on the textures and lights), and every direction that cannot leave the room
through any opening from anywhere inside it (d . n_out <= 0 for every opening's outward
normal: those solid angles are covered by geometry and lights from everywhere in the room)
is masked to zero. The far field is distant, so every capture position sees the same radiance
in a direction. Samples far off their direction's median are left out: in log luminance, as
for the textures; but where a direction's median is in the sensor noise (a night) in linear
luminance (:func:`distant_inliers`), since there the logarithms spread over decades, the log
test drops the negative noise alone and keeps what the model lacks between the probe and the
opening (a table in front of a night window, the lit wall in a pixel at the window's edge,
100 - 1000 x the night). Directions that can leave but that no capture position saw leaving are
filled by pull-push from the observed ones (marked in the confidence texture); with
openings, a renderer only ever sees them through an opening, and a point by a window sees
many of them (0.5 m before the take's 1.5 x 1.2 m window, 66 - 86 % of what it sees through it
per face at 512 px; the grid's probes, 2.5 m off, see a narrow cone). Pull-push extends the
edge of what was seen tens of degrees (a sunlit ground's radiance over the whole lower half);
:data:`FILL_MODE` can fill in log radiance instead, or with the robust mean of what was seen
(:func:`fill_unobserved`).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5. Debevec, P. (1998). Rendering synthetic objects into real scenes
(the distant scene as an environment).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..capture.colour import luminance_weights
from ..errors import SettingsError
from ..probe.latlong import latlong_directions, latlong_solid_angles, world_to_latlong
from .reproject import bin_medians, pull_push, robust_means
from .reprojection.robust import MAD_TO_SIGMA, MIN_REJECT_SAMPLES

__all__ = ["FarField", "far_field_dome", "escape_mask", "distant_inliers", "fill_unobserved", "DISTANT_REJECT",
           "DISTANT_DARK_ONLY", "FILL_MODE", "FILL_MODES", "FILL_LOG_FLOOR", "FILL_BRIGHT_CLIP"]

log = logging.getLogger(__name__)

#: Reject escaped samples by their direction's linear-luminance median (:func:`distant_inliers`).
#: On: measured on the full-size family's 14 rooms with windows (docs/spatial_family.md, "Night
#: windows at full size (eighth session, HC)"): the stage's night domes' mean error seed 20 161
#: -> 5 %, seed 10 25 -> 9 %; the sunlit, overcast, courtyard and interior ones (10 rooms, their
#: probe images in the true room) within 0.2 points.
DISTANT_REJECT = True

#: Only where a texel's median is in the noise (:data:`DISTANT_NOISE_SIGMAS`; sensor noise:
#: a night); elsewhere the log rejection alone, as before.
DISTANT_DARK_ONLY = True

#: ...where the median is within this many robust (1.4826 MAD) deviations of zero: 1, the signal
#: under the noise (3 also took in wide-spread sunlit texels: courtyard domes' mean error 1.4 ->
#: 2.9 %; 1 left the full-size sunlit, overcast and courtyard domes within 0.2 points).
DISTANT_NOISE_SIGMAS = 1.0

#: How the directions no capture position saw are filled (:func:`fill_unobserved`):
#: ``"pull-push"`` (the default: linear pull-push from the observed texels), ``"log"`` (pull-push
#: in log radiance) or ``"robust-mean"`` (one colour, the solid-angle-weighted mean of the observed
#: texels no brighter than :data:`FILL_BRIGHT_CLIP` x their median luminance: what was seen,
#: without its compact bright sources). Measured by swapping the direct far-field term at the
#: points 0.5 m before a window (the rest of the model as rendered; mean error of the point,
#: pull-push / log / robust-mean): the take of seed 0 at 512 px (a fixed probe, the courtyard)
#: 15.7 / 9.5 / 4.2 %; the room family's seed 14 at full size (courtyard, two windows)
#: by_window_0 26.0 / 14.1 / 4.5 %, by_window_1 13.1 / 14.1 / 12.6 %; seed 1 (sunset)
#: by_window_0 11.6 / 12.3 / 12.0 %; seed 2 (sun) by_window_0 47.2 / 46.9 / 46.7 % (the point
#: stands in the sun's beam through the window, no probe does: the dome has no sun there, no
#: fill gives one); their other points within 1 point every way; seed 0's take at 128 px (the
#: test configuration) 2.4 / 7.4 / 13.8 % (its +X wall 22 cm inside and its lights 1.2 nits low
#: on +X offset the far field's excess there); seed 3 (overcast, passing) by_window_0 0.6 / 0.6 /
#: 1.3 %, corner_1 0.8 / 0.8 / 2.5 %. Not run over the other passing window rooms nor the takes'
#: tests: the default stays.
FILL_MODE = "pull-push"

#: Fill modes :data:`FILL_MODE` takes.
FILL_MODES = ("pull-push", "log", "robust-mean")

#: Radiance floor of the log fill, a share of the observed texels' solid-angle-weighted mean
#: (per channel): a night's noise-negative texels are held there instead of at -inf in the logs.
FILL_LOG_FLOOR = 0.01

#: The robust-mean fill leaves out observed texels brighter than this many times the observed
#: median luminance (a sun, a lamp in the far field: compact, and no reason to be everywhere).
FILL_BRIGHT_CLIP = 10.0

#: Relative floor of the linear spread, as the log rejection's ``min_log_spread`` (0.1): a
#: direction whose samples agree within noise-free footprint differences keeps them all.
DISTANT_MIN_REL_SPREAD = 0.1


def distant_inliers(keys: ArrayLike, y: ArrayLike, *, reject_k: float = 3.0,
                    min_rel_spread: float = DISTANT_MIN_REL_SPREAD,
                    noise_sigmas: float | None = None) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Samples within ``reject_k`` robust deviations of their bin's median, in linear luminance.

    Parameters
    ----------
    keys : (N,) int
        Dome texel of each sample.
    y : (N,) float
        Luminance of each sample (may be negative: sensor noise).
    reject_k : float
        Outliers are ``|y - median| > reject_k * max(1.4826 MAD, min_rel_spread * |median|)``.
    min_rel_spread : float
        Floor of the spread relative to the median.
    noise_sigmas : float, optional
        A bin is noisy when its median is within this many robust deviations of zero
        (default :data:`DISTANT_NOISE_SIGMAS`).

    Returns
    -------
    inliers, noisy : (N,) bool
        ``inliers``: every sample of a bin with fewer than 3 samples is one. ``noisy``: the
        sample's bin has its median within ``noise_sigmas`` robust deviations of zero (its sign
        is in the noise: the log-luminance test cannot judge it).
    """
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    v = np.asarray(y, dtype=np.float64).reshape(-1)
    noise_sigmas = DISTANT_NOISE_SIGMAS if noise_sigmas is None else noise_sigmas
    if len(k) == 0:
        return np.ones(0, bool), np.zeros(0, bool)
    uk, cnt, med_b = bin_medians(k, v)
    at = np.searchsorted(uk, k)                  # each sample's bin
    med = med_b[at]
    dev = np.abs(v - med)
    mad = bin_medians(k, dev)[2][at] * MAD_TO_SIGMA
    lim = float(reject_k) * np.maximum(mad, float(min_rel_spread) * np.abs(med))
    ok = (dev <= lim) | (cnt[at] < MIN_REJECT_SAMPLES)
    return ok, np.abs(med) <= float(noise_sigmas) * mad


@dataclass(frozen=True, eq=False)
class FarField:
    """A far-field lat-long dome (OpenEXR / UsdLux orientation, world frame).

    ``image`` (H, W, 3) float32 radiance (nits); ``count`` samples per texel; ``observed``
    texels with at least one sample; ``mask`` directions that can leave the room (outside it
    the dome is 0); ``stats`` the solid angles observed, masked and filled.
    """

    image: NDArray[np.float32]
    count: NDArray[np.float32]
    observed: NDArray[np.bool_]
    mask: NDArray[np.bool_]
    stats: Mapping[str, Any] = field(default_factory=dict)

    #: channel names of :meth:`confidence` (alphabetical, as OpenEXR stores them)
    CONFIDENCE_CHANNELS = ("count", "mask", "observed")

    def confidence(self) -> NDArray[np.float32]:
        """(H, W, 3): sample count, mask (0/1: can leave the room), observed (0/1)."""
        return np.stack([self.count, self.mask.astype(np.float32), self.observed.astype(np.float32)], axis=-1)


def _dome_means(keys: NDArray, rad: NDArray, wt: NDArray, n: int, reject_k: float, frames: ArrayLike | None,
                luminance: ArrayLike | None) -> tuple[dict[str, Any], NDArray[np.bool_]]:
    """Per-texel robust means: log-luminance rejection, and (:data:`DISTANT_REJECT`) the linear one
    where a texel's median is in the noise (:data:`DISTANT_DARK_ONLY`) or everywhere; returns them
    and the samples the linear test kept."""
    g = None if frames is None else np.asarray(frames).reshape(-1)
    if not DISTANT_REJECT:
        r = robust_means(keys, rad, wt, n, reject_k=reject_k, groups=g, luminance=luminance)
        return r, np.ones(len(keys), bool)
    lum = luminance_weights() if luminance is None else np.asarray(luminance, dtype=np.float64)
    far, noisy = distant_inliers(keys, rad @ lum, reject_k=reject_k)
    lin = noisy if DISTANT_DARK_ONLY else np.ones(len(keys), bool)
    far = far | ~lin
    parts = []
    # the linear test replaces the log one where it acts: under read noise a dark texel's negative
    # samples sit decades below the median in ln Y, and the log test would drop them alone (a bias)
    for sel, k in ((lin & far, np.inf), (~lin, reject_k)):
        if sel.any():
            parts.append(robust_means(keys[sel], rad[sel], wt[sel], n, reject_k=k,
                                      groups=None if g is None else g[sel], luminance=luminance))
    r = {key: sum(p[key] for p in parts) for key in parts[0]} if parts else robust_means(keys, rad, wt, n)
    return r, far


def fill_unobserved(mean: ArrayLike, observed: ArrayLike, solid_angle: ArrayLike | None = None, *,
                    mode: str | None = None, luminance: ArrayLike | None = None) -> NDArray[np.float64]:
    """Fill the texels no sample reached from the observed ones.

    Parameters
    ----------
    mean : (H, W, 3) array_like
        Per-texel radiance where ``observed``; anything elsewhere.
    observed : (H, W) bool array_like
    solid_angle : (H, W) array_like, optional
        Texel solid angles (default the lat-long's).
    mode : str, optional
        One of :data:`FILL_MODES` (default :data:`FILL_MODE`). ``"pull-push"``: Gortler et al.
        (1996). ``"log"``: the same in log radiance, the observed values floored at
        :data:`FILL_LOG_FLOOR` of their solid-angle-weighted mean. ``"robust-mean"``: every
        unobserved texel the solid-angle-weighted mean of the observed texels whose luminance is
        at most :data:`FILL_BRIGHT_CLIP` x the observed median. Both fall back to pull-push where
        what they need is not positive (a night in the noise).
    luminance : (3,) array_like, optional
        Luminance weights (default :func:`usdibl.capture.colour.luminance_weights`).

    Returns
    -------
    (H, W, 3) float64
        Observed texels exactly as given; the others filled.

    Raises
    ------
    SettingsError
        An unknown mode (also a ``ValueError``).
    """
    img = np.asarray(mean, dtype=np.float64)
    obs = np.asarray(observed, dtype=bool)
    mode = FILL_MODE if mode is None else str(mode)
    if mode not in FILL_MODES:
        raise SettingsError(f"far-field fill must be one of {', '.join(FILL_MODES)}, got {mode!r}")
    if not obs.any():
        return np.zeros(img.shape, np.float64)
    h, w = obs.shape
    sa = (np.broadcast_to(latlong_solid_angles(w, h).reshape(h, -1), (h, w)) if solid_angle is None
          else np.asarray(solid_angle, dtype=np.float64))
    if mode == "log":
        level = (img[obs] * sa[obs][:, None]).sum(axis=0) / float(sa[obs].sum())
        if np.all(level > 0):
            lg = np.log(np.maximum(img, FILL_LOG_FLOOR * level))
            filled = np.exp(pull_push(np.where(obs[..., None], lg, 0.0), obs.astype(np.float64)).astype(np.float64))
            return np.where(obs[..., None], img, filled)
    elif mode == "robust-mean":
        lum = luminance_weights() if luminance is None else np.asarray(luminance, dtype=np.float64)
        y = img[obs] @ lum
        med = float(np.median(y))
        keep = y <= FILL_BRIGHT_CLIP * med
        if med > 0 and keep.any():
            wt = sa[obs][keep]
            level = (img[obs][keep] * wt[:, None]).sum(axis=0) / float(wt.sum())
            if np.all(level >= 0):
                return np.where(obs[..., None], img, level)
    return np.where(obs[..., None], img, pull_push(img, obs.astype(np.float64)).astype(np.float64))


def escape_mask(width: int, openings: Sequence[Mapping[str, Any]] | None, *, margin: float = 0.0) -> NDArray[np.bool_]:
    """Lat-long directions that can leave the room through some opening.

    A direction d leaves through a planar opening with outward normal n from some point inside
    the room exactly when d . n > 0 (the room spans the opening's whole half-space side).
    ``openings`` entries carry ``normal_out`` (world); None or empty: every direction.
    """
    h = width // 2
    d = latlong_directions(width, h, np.float64)
    if not openings:
        return np.ones((h, width), bool)
    m = np.zeros((h, width), bool)
    for op in openings:
        n = np.asarray(op["normal_out"], dtype=np.float64)
        m |= (d @ n) > margin
    return m


def far_field_dome(
    dirs: ArrayLike,
    radiance: ArrayLike,
    *,
    width: int = 256,
    openings: Sequence[Mapping[str, Any]] | None = None,
    weights: ArrayLike | None = None,
    frames: ArrayLike | None = None,
    reject_k: float = 3.0,
    luminance: ArrayLike | None = None,
) -> FarField:
    """The far-field dome from the samples that left the model.

    Parameters
    ----------
    dirs, radiance : (N, 3) array_like
        World directions and RGB radiance of the escaped samples.
    width : int
        Dome width W (height W / 2).
    openings : sequence of mappings, optional
        The model's openings (``normal_out``); directions that cannot leave through any are
        masked. None or empty with escaped samples: no mask (an open scene).
    reject_k : float
        Robust rejection, as :func:`usdibl.spatial.reproject.robust_means` (log luminance), and
        in linear luminance where a texel's median is in the noise (:func:`distant_inliers`;
        ``stats["rejected_not_distant"]`` counts the samples that left out).
    luminance : (3,) array_like, optional
        Luminance weights of the working space (:func:`usdibl.capture.colour.luminance_weights`)
        the robust rejection measures luminance with; default: of ``lin_rec709_scene``.

    Returns
    -------
    FarField

    Raises
    ------
    SettingsError
        An odd width or one below 2 (also a ``ValueError``).
    """
    w = int(width)
    if w < 2 or w % 2:
        raise SettingsError(f"dome width must be even and >= 2, got {width}")
    h = w // 2
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(radiance, dtype=np.float64).reshape(-1, 3)
    mask = escape_mask(w, openings)
    sa = np.broadcast_to(latlong_solid_angles(w, h).reshape(h, -1), (h, w))
    if len(d) == 0:
        img = np.zeros((h, w, 3), np.float32)
        return FarField(img, np.zeros((h, w), np.float32), np.zeros((h, w), bool), mask,
                        {"samples": 0, "observed_sr": 0.0, "mask_sr": float(sa[mask].sum()), "filled_sr": 0.0})
    u, v = world_to_latlong(d)
    i = np.clip(np.floor(u * w).astype(np.int64), 0, w - 1)
    j = np.clip(np.floor(v * h).astype(np.int64), 0, h - 1)
    keys = j * w + i
    wt = np.ones(len(d)) if weights is None else np.asarray(weights, dtype=np.float64)
    r, far = _dome_means(keys, rad, wt, w * h, reject_k, frames, luminance)
    mean = r["mean"].reshape(h, w, 3)
    count = r["count"].reshape(h, w)
    observed = count > 0
    filled = fill_unobserved(mean, observed, sa, luminance=luminance)
    img = np.where(mask[..., None], filled, 0.0).astype(np.float32)
    stats = {"samples": int(len(d)), "rejected": int(r["rejected"]), "width": w,
             "rejected_not_distant": int((~far).sum()),
             "observed_sr": float(sa[observed].sum()), "mask_sr": float(sa[mask].sum()),
             "filled_sr": float(sa[mask & ~observed].sum()),
             "observed_outside_mask_sr": float(sa[observed & ~mask].sum())}
    log.info("far field: %d samples, %.3f sr observed, %.3f sr can leave the room, %.3f sr filled",
             stats["samples"], stats["observed_sr"], stats["mask_sr"], stats["filled_sr"])
    return FarField(img, count.astype(np.float32), observed, mask, stats)
