"""The far field over a probe video: a time-sampled far-field dome (issue 15 part 2).

The static far field (:mod:`usdibl.spatial.farfield`) is a world-aligned lat-long of what leaves
the room through its cut openings. During the take the probe sees part of it again, through the
same openings (a cloud over the sun, a car passing). For every frame (lat-long, in the probe's
frame, ``world_from_probe`` per frame):

1. *Seen texels.* A frame pixel is seen through an opening when the ray from the probe
   position along its centre crosses an opening (the opening's rectangle shrunk by
   :data:`OPENING_INSET` of each half-extent, and by :data:`EDGE_MARGIN_PX` frame pixels at the
   crossing's distance, so no pixel blending the window frame with the sky counts) and, with an
   ``occluded`` callable, nothing of the reconstructed geometry stands before the opening.
   The far field is distant: its radiance depends on direction alone, so each seen pixel is
   binned into the dome texel of its world direction (as the static stage bins its samples;
   a point read at texel centres put the take's mean 3.7 % off, bilinear reads over a texel
   up to 3x off a texel next to the sun) and a texel's radiance is its pixels' mean; its
   static reference is the dome over each of its pixels' footprints
   (:func:`_footprint_reference`: a rotated or moved probe's pixel straddles texels). Frames
   coarser than the dome are compared with it at their own resolution (the dome averaged over
   blocks of texels, a power of two a side, so each frame pixel meets the dome over its own
   footprint).
2. *The frame's dome.* Per texel the luminance ratio frame / static; the ratios further than
   :data:`ROBUST_MADS` scaled MADs from their median are rejected and the rest give a
   per-channel ratio of solid-angle-weighted sums (float64): the whole dome is the static one
   times that ratio (a cloud dims all of it; the static dome, a mean over the spatial capture's
   samples, is the better estimate where the ratio explains the frame), and the seen texels the
   ratio does not explain (the rejected ones) take the frame's own radiance (a car passing
   changes only what it covers). A moving probe sees other texels in each frame, and the
   static dome's own per-texel error moved its ratio with them: the frames' levels are solved
   jointly over the texels they share (:func:`_joint_levels`).
   Only texels the static capture observed enter the ratio: a texel the static stage filled by
   pull-push (no capture position saw it) is no reference, and where the take sees it the
   frame's dome takes the frame's radiance.
3. *Unseen frames.* A frame with fewer than :data:`MIN_TEXELS` seen texels is not measured: its
   ratio is interpolated between the nearest measured frames (held at the ends) and flagged.
4. *Model only what the scene requires.* The far field's mean radiance per frame (solid-angle
   weighted luminance over the mask); it varies when the mean leaves its median over the take by
   more than ``tolerance`` plus :data:`NOISE_SIGMAS` standard errors of one frame's ratio (the
   kept ratios' robust spread / sqrt(effective texels, the sums' radiance weights counted),
   median over the frames). A far field that does not
   vary gets no time samples. Where it varies, greedy held segments (a segment holds its first
   frame while every later frame's mean stays within the same bound of it) say which frames get
   a texture: one float32 EXR per segment, held by USD until the next. A far field that does
   not vary but sits at another level than the static dome's over the whole take (the median
   mean radiance off by more than the bound) gets one texture, the static dome times the
   median ratio, and no time samples.

A change that leaves the mean radiance within the bound (a small car far off in a wide sky) is
not sampled: the decision is on the mean, the quantity a diffuse set is lit by.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from numpy.typing import NDArray

from ..errors import CaptureError
from ..probe.latlong import latlong_solid_angles, latlong_to_world, world_to_latlong
from .farfield import fill_unobserved
from .light_tracking import REC709_LUMA, Occluder, fill_unmeasured, frame_pixel_dirs

__all__ = ["FarFieldTrack", "track_far_field", "seen_through_openings", "held_far_field_segments",
           "frame_dome", "pool_unobserved", "POOL_UNOBSERVED", "FAR_VARY_TOLERANCE", "OPENING_INSET", "EDGE_MARGIN_PX", "MIN_TEXELS", "ROBUST_MADS", "NOISE_SIGMAS"]

#: The far field varies when its mean radiance leaves its median over the take by more than this
#: (relative): 1 %, the lights' tolerance (:data:`usdibl.spatial.light_tracking.VARY_TOLERANCE`).
FAR_VARY_TOLERANCE = 0.01
#: Fraction of each half-extent of an opening trimmed before testing a crossing: an opening found
#: a few centimetres off (the openings' fit on the sample rooms: 2-5 cm of a 1-2 m window) still
#: sees only sky through the trimmed rectangle.
OPENING_INSET = 0.1
#: Frame pixels kept clear of the trimmed opening's edge (at the crossing's distance): a pixel
#: reaches half a pixel around its centre, and a supersampled or unwarped frame blends half a
#: pixel more.
EDGE_MARGIN_PX = 1.0
#: Seen texels below which a frame does not measure the far field (the lights' MIN_PIXELS
#: rule: one texel is one noisy sample that the robust mean cannot judge). 2, not more: 64-px
#: frames of the take's 1.5 x 1.2 m window at 3 m leave 3 blocks inside the margins, and they
#: track its sky within 0.7 %.
MIN_TEXELS = 2
#: Sub-pixel rays per axis over which a frame pixel's static reference is integrated
#: (:func:`_footprint_reference`): 4, the frames' pixel spans 4 x 4 texels of the take's 256-px
#: dome at 64 px.
FOOTPRINT_SUBRAYS = 4
#: Weight of the prior "the static dome is right at this texel" in :func:`_joint_levels`, per
#: unit of the texel's own weight: (frame noise / static-dome error)^2, (5 % / 20 %)^2 on the
#: take family's moving takes (64 x 32 frames integrated over their pixels; the 256-px dome from
#: 128-px point-sampled panoramas).
STATIC_PRIOR = 0.0625
#: Scaled MADs beyond which a texel's ratio is rejected from the frame's global ratio (3 sigma).
ROBUST_MADS = 3.0
#: Standard errors of the per-frame ratio added to the tolerance (as the lights' NOISE_SIGMAS).
NOISE_SIGMAS = 3.0
#: Pool what the take sees of the texels the static capture never observed (:func:`pool_unobserved`):
#: each measured frame's radiance there, divided by that frame's level, is an observation of the
#: far field at the static dome's level; their mean joins the static dome's observed texels and
#: the rest of the dome is filled again from the wider set (as the static stage fills), for every frame. Without
#: it a frame's dome takes the frame's own radiance at the texels that frame sees, and every
#: other frame keeps the static fill there. Off: not yet measured on the take family's moving
#: takes (a fixed probe, seed 0 at 512 px, sees no texel the static grid did not: no change).
POOL_UNOBSERVED = False


@dataclass(frozen=True)
class FarFieldTrack:
    """The far field over the take.

    Attributes
    ----------
    frames : tuple of int
    ratio : (F, 3) float64
        Per-channel ratio of the frame's far field over the static one (the seen texels' robust
        sums; interpolated where unseen).
    mean_radiance : (F,) float64
        Solid-angle-weighted mean luminance over the mask of each frame's dome (nits).
    static_mean : float
        The same of the static dome.
    seen : (F,) int
        Seen texels per frame (of those the static capture observed: the ratio's).
    measured : (F,) bool
        False where the frame saw fewer than :data:`MIN_TEXELS` texels.
    varies : bool
    max_change : float
        Largest relative deviation of ``mean_radiance`` from its median.
    noise : float
        Relative standard error of one frame's ratio (median over the measured frames).
    segments : list of [int, int]
        Held segments (first, last frame number); one texture each where it varies.
    steady_dome : (H, W, 3) float32 or None
        Where it does not vary but its level over the take is off the static dome's by more
        than the bound: the one dome (static x the median ratio over the measured frames).
    flags : tuple of str
        ``never-seen``, ``unseen-frames``.
    """

    frames: tuple[int, ...]
    ratio: NDArray[np.float64]
    mean_radiance: NDArray[np.float64]
    static_mean: float
    seen: NDArray[np.int64]
    measured: NDArray[np.bool_]
    varies: bool
    max_change: float
    noise: float
    segments: list[list[int]]
    flags: tuple[str, ...] = ()
    domes: Mapping[int, NDArray[np.float32]] = field(default_factory=dict, repr=False)
    #: a steady far field at another level than the static dome's (its median mean radiance off
    #: the static one by more than the bound): the static dome x the median ratio, one texture
    steady_dome: NDArray[np.float32] | None = field(default=None, repr=False)

    @property
    def unseen_frames(self) -> list[int]:
        """Frame numbers whose far field is interpolated."""
        return [int(self.frames[i]) for i in np.flatnonzero(~self.measured)]

    def as_dict(self) -> dict:
        """JSON-able summary."""
        return {"varies": self.varies, "max_change": self.max_change, "noise": self.noise,
                "static_mean_radiance": self.static_mean, "flags": list(self.flags),
                "unseen_frames": self.unseen_frames, "segments": [list(s) for s in self.segments],
                "mean_radiance": [float(m) for m in self.mean_radiance],
                "steady_offset": self.steady_dome is not None,
                "seen_texels": [int(s) for s in self.seen]}


def seen_through_openings(dirs: NDArray[np.float64], origin: NDArray[np.float64],
                          openings: Sequence[Mapping[str, Any]], pixel_rad: float,
                          occluded: Occluder | None = None) -> NDArray[np.bool_]:
    """Which world directions ``dirs`` (N, 3) leave from ``origin`` through a (trimmed) opening.

    ``openings``: ``corners`` (4, 3) world, in order around the rectangle, and ``normal_out``.
    ``pixel_rad``: the frame's pixel angle (rad), for the :data:`EDGE_MARGIN_PX` margin.
    """
    out = np.zeros(dirs.shape[0], bool)
    o = np.asarray(origin, np.float64)
    for op in openings:
        c = np.asarray(op["corners"], np.float64).reshape(4, 3)
        n = np.asarray(op["normal_out"], np.float64)
        n = n / np.linalg.norm(n)
        centre = c.mean(axis=0)
        e1, e2 = c[1] - c[0], c[3] - c[0]
        hw, hh = 0.5 * np.linalg.norm(e1), 0.5 * np.linalg.norm(e2)
        a1, a2 = e1 / (2 * hw), e2 / (2 * hh)
        denom = dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((centre - o) @ n) / denom
        ok = (denom > 0) & (t > 0) & np.isfinite(t)
        p = o + np.where(ok, t, 0.0)[:, None] * dirs - centre
        margin = np.where(ok, t, 0.0) * EDGE_MARGIN_PX * pixel_rad
        ok &= np.abs(p @ a1) <= hw * (1 - OPENING_INSET) - margin
        ok &= np.abs(p @ a2) <= hh * (1 - OPENING_INSET) - margin
        if occluded is not None and ok.any():
            idx = np.flatnonzero(ok)
            blocked = np.asarray(occluded(np.broadcast_to(o, (idx.size, 3)), dirs[idx], t[idx]), bool)
            ok[idx[blocked]] = False
        out |= ok
    return out


def _frame_ratio(meas: NDArray[np.float64], ref: NDArray[np.float64], sa: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], float, NDArray[np.bool_], tuple[NDArray, NDArray, NDArray]]:
    """(per-channel ratio (3,), relative standard error, outliers (N,) bool, the kept texels
    (their positions in the input, luminance ratios, weights)) of the seen
    texels' radiance over the static dome's: texels rejected in luminance (3 scaled MADs), then
    the ratio of the kept texels' solid-angle-weighted sums (the far field's mean radiance is
    such a sum: on the take's courtyard, 12 texels a frame, the sums put the mean 0.13 % off the
    truth where the median of the ratios put it 2.6 % and their radiance-weighted median 2.5 %;
    the price: texels half under a passing car that survive the rejection pull the sums, 3 % for
    a car over 2 of 12 seen texels).

    The outliers (rejected from the ratio, or with a static radiance of 0) are the texels whose
    change the global ratio does not explain: the frame's dome takes their own radiance.
    """
    y_ref = ref @ REC709_LUMA
    ok = np.isfinite(meas).all(axis=1) & (y_ref > 0)
    if ok.sum() < MIN_TEXELS:
        return np.ones(3), math.nan, np.isfinite(meas).all(axis=1), (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    y = (meas[ok] @ REC709_LUMA) / y_ref[ok]
    med = float(np.median(y))
    mad = 1.4826 * float(np.median(np.abs(y - med)))
    keep = np.abs(y - med) <= max(ROBUST_MADS * mad, 1e-9 * max(abs(med), 1.0))
    wt = sa[ok][keep][:, None]
    num = (meas[ok][keep] * wt).sum(axis=0, dtype=np.float64)
    den = (ref[ok][keep] * wt).sum(axis=0, dtype=np.float64)
    ratio = np.where(den > 0, num / np.where(den > 0, den, 1.0), med)
    # the sums weight each texel by its static radiance: their standard error is the ratios'
    # spread over the square root of the effective count (sum w)^2 / sum w^2, not of the count
    w_lum = (ref[ok][keep] @ REC709_LUMA) * sa[ok][keep]
    n_eff = float(w_lum.sum()) ** 2 / max(float((w_lum * w_lum).sum()), 1e-300)
    sem = mad / max(abs(med), 1e-12) / math.sqrt(max(n_eff, 1.0))
    outlier = np.isfinite(meas).all(axis=1)
    outlier[np.flatnonzero(ok)[keep]] = False
    return ratio, sem, outlier, (np.flatnonzero(ok)[keep], y[keep], w_lum)


def _change_noise(sem: NDArray[np.float64], kept: Sequence[tuple[NDArray, NDArray, NDArray] | None]
                  ) -> NDArray[np.float64]:
    """Per frame, the relative standard error of its ratio *against the take's other frames*.

    The spread of a frame's per-texel ratios (``sem``) holds two parts: each texel's own
    deviation from the static dome (the frame's pixels and the dome binned differently: the
    same in every frame that sees the texel) and the frame's noise. When every measured frame
    keeps exactly the same texels (a fixed probe, nothing rejected differently), the first part
    is the same in every frame's ratio of sums and cancels from frame to frame: each texel is
    divided by its median ratio over the take and the first-order standard error of the
    quotients' weighted mean (the sums' weights) is the frame's noise. Otherwise (a moving
    probe's new texels, a texel rejected in one frame and kept in the next: its deviation moves
    the sums) ``sem`` stays. On the 4-frame interreflecting take (64 x 32 frames, the same 3
    texels every frame) ``sem`` put the noise at 14.6 % and the bound at 45 %, so the cloud's
    40 % dimming in frame 1003 went unsampled, while the ratios tracked the sky within 0.5 %.
    """
    frames = [k for k, t in enumerate(kept) if t is not None]
    if len(frames) < 2 or any(not np.array_equal(np.sort(kept[k][0]), np.sort(kept[frames[0]][0])) for k in frames):
        return np.asarray(sem, np.float64)
    out = np.array(sem, np.float64)
    order = [np.argsort(kept[k][0]) for k in frames]
    y = np.stack([kept[k][1][o] for k, o in zip(frames, order)])   # (frames, texels), one texel order
    med = np.median(y, axis=0)
    if y.shape[1] < MIN_TEXELS or not np.all(med > 0):
        return out
    for row, (k, o) in enumerate(zip(frames, order)):
        d, w = y[row] / med, kept[k][2][o]
        dm = float((w * d).sum() / max(float(w.sum()), 1e-300))
        out[k] = math.sqrt(float((w * w * (d - dm) ** 2).sum())) / max(float(w.sum()), 1e-300) / max(abs(dm), 1e-12)
    return out


def held_far_field_segments(means: NDArray[np.float64], frames: Sequence[int], bound: float) -> list[list[int]]:
    """Greedy held segments of per-frame mean radiance: a segment holds its first frame while
    every later frame's mean stays within ``bound`` (relative) of it."""
    segments, start = [], 0
    for i in range(1, len(frames) + 1):
        if i == len(frames) or abs(means[i] - means[start]) > bound * max(abs(means[start]), 1e-12):
            segments.append([int(frames[start]), int(frames[i - 1])])
            start = i
    return segments


def _measure_frames(static: NDArray, mask: NDArray[np.bool_], observed: NDArray[np.bool_],
                    openings: Sequence[Mapping[str, Any]], images: Sequence[NDArray], poses: NDArray[np.float64],
                    frames: Sequence[int], occluded: Occluder | None) -> tuple[NDArray, NDArray, NDArray, list]:
    """Per frame: ratio (F, 3), standard error (F,), seen texels (F,), and the seen (flat texel
    indices, radiance) of each frame.

    Each frame pixel whose centre ray leaves through an opening is binned into the dome texel of
    its direction (as the static stage bins its samples); a texel's radiance is the mean of its
    pixels. Only texels the static capture ``observed`` enter the ratio; the others (filled in
    the static dome) take the frame's radiance.
    """
    h, w = mask.shape
    flat_static = np.asarray(static, np.float64).reshape(-1, 3)
    flat_observed = np.asarray(observed, bool).reshape(-1)
    sa = np.broadcast_to(latlong_solid_angles(w, h).reshape(h, -1), (h, w)).reshape(-1)
    n = len(images)
    ratio, sem, seen = np.ones((n, 3)), np.full(n, math.nan), np.zeros(n, np.int64)
    per_frame, kept = [], []
    dirs_cache: dict[tuple[int, int], NDArray[np.float64]] = {}
    for k in range(n):
        img = np.asarray(images[k])
        fh, fw = img.shape[:2]
        world = frame_pixel_dirs(img, frames[k], dirs_cache) @ poses[k, :3, :3].T
        texel = _texel_of(world, w, h)
        cand = np.flatnonzero(mask.reshape(-1)[texel])
        ok = seen_through_openings(world[cand], poses[k, :3, 3], openings, math.pi / fh, occluded)
        pix, tex = cand[ok], texel[cand[ok]]
        pred, valid = _footprint_reference(flat_static, flat_observed, pix, fh, fw, poses[k, :3, :3], w, h)
        counts = np.bincount(tex, minlength=h * w)
        idx = np.flatnonzero(counts)
        rgb = np.stack([np.bincount(tex, weights=img.reshape(-1, img.shape[-1])[pix, c].astype(np.float64),
                                    minlength=h * w)[idx] for c in range(3)], axis=1) / counts[idx, None]
        n_valid = np.bincount(tex, weights=valid.astype(np.float64), minlength=h * w)[idx]
        ref = np.stack([np.bincount(tex, weights=np.where(valid, pred[:, c], 0.0), minlength=h * w)[idx]
                        for c in range(3)], axis=1) / np.maximum(n_valid, 1.0)[:, None]
        obs = n_valid == counts[idx]
        seen[k] = int(obs.sum())
        outlier = np.ones(idx.size, bool)
        kept.append(None)
        if seen[k] >= MIN_TEXELS:
            ratio[k], sem[k], outlier[obs], (pos, y, wt) = _frame_ratio(rgb[obs], ref[obs], sa[idx[obs]])
            kept[k] = (idx[obs][pos], y, wt)
        per_frame.append((idx[outlier], rgb[outlier]))
    return ratio, _change_noise(sem, kept), seen, per_frame, kept


def _joint_levels(ratio: NDArray[np.float64], kept: Sequence[tuple[NDArray, NDArray, NDArray] | None]
                  ) -> NDArray[np.float64]:
    """The frames' far-field levels solved jointly over the texels they share (a moving probe).

    A texel's luminance ratio in frame k is the frame's level times the static dome's own error
    there (its capture's pixels binned and point-sampled differently from the take's: 10-25 %
    per texel on the take family's moving takes, where the take's frames agree with each other
    within a few per cent). A fixed probe keeps the same texels in every frame and its ratio of
    sums cancels that error from frame to frame; a moving probe sees other texels in each frame,
    and its ratio moved with them (seed 6: 1.57 where the sky was unchanged). Here, in logs, the
    weighted least squares ``log y_kt = a_k + b_t`` with a prior ``b_t ~ 0`` of weight
    :data:`STATIC_PRIOR` (relative to the texel's own weight: the frames' noise over the static
    dome's, squared) gives each frame's level ``exp(a_k)``; the per-channel ratio keeps its
    colour and takes that luminance. Unchanged when every measured frame kept the same texels.
    """
    frames = [k for k, t in enumerate(kept) if t is not None and len(t[0])]
    if len(frames) < 2 or all(np.array_equal(np.sort(kept[k][0]), np.sort(kept[frames[0]][0])) for k in frames):
        return ratio
    tex = np.concatenate([kept[k][0] for k in frames])
    ly = np.log(np.maximum(np.concatenate([kept[k][1] for k in frames]), 1e-12))
    wt = np.maximum(np.concatenate([kept[k][2] for k in frames]), 1e-300)
    fr = np.concatenate([np.full(len(kept[k][0]), i) for i, k in enumerate(frames)])
    uniq, ti = np.unique(tex, return_inverse=True)
    prior = STATIC_PRIOR * np.bincount(ti, weights=wt, minlength=uniq.size) / np.bincount(ti, minlength=uniq.size)
    nf, nt, m = len(frames), uniq.size, tex.size
    # the design matrix is sparse (two ones a measurement, one a prior row): a long take's
    # frames x texels would not fit densely
    sw = np.sqrt(np.concatenate([wt, prior]) / float(wt.max()))
    r = np.concatenate([np.arange(m), np.arange(m), m + np.arange(nt)])
    c = np.concatenate([fr, nf + ti, nf + np.arange(nt)])
    design = scipy.sparse.csr_matrix((sw[r], (r, c)), shape=(m + nt, nf + nt))
    a = scipy.sparse.linalg.lsqr(design, np.concatenate([ly, np.zeros(nt)]) * sw, atol=1e-12, btol=1e-12,
                                 iter_lim=20 * (nf + nt))[0][:nf]
    out = np.array(ratio, np.float64)
    for i, k in enumerate(frames):
        lum = float(out[k] @ REC709_LUMA)
        if lum > 0:
            out[k] *= math.exp(a[i]) / lum
    return out


def _footprint_reference(flat_static: NDArray[np.float64], flat_observed: NDArray[np.bool_], pix: NDArray[np.int64],
                         fh: int, fw: int, rot: NDArray[np.float64], w: int, h: int
                         ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The static dome over each frame pixel's footprint: the mean of the dome (at the frames'
    resolution) along :data:`FOOTPRINT_SUBRAYS` x :data:`FOOTPRINT_SUBRAYS` sub-pixel rays of
    the pixels ``pix`` (rotated to world by ``rot``), and whether at least half of them meet an
    observed texel (the mean is over those). A frame pixel integrates its footprint; a rotated
    or moved probe's pixel straddles the dome's texels, so comparing it with the one texel of
    its centre (as a fixed, axis-aligned probe may) mixes the sky's gradient into the ratio."""
    row, col = np.divmod(pix, fw)
    acc, cnt = np.zeros((pix.size, 3)), np.zeros(pix.size)
    n = FOOTPRINT_SUBRAYS
    for a in range(n):
        for b in range(n):
            d = np.asarray(latlong_to_world((col + (a + 0.5) / n) / fw, (row + (b + 0.5) / n) / fh), np.float64)
            t = _texel_of(d @ rot.T, w, h)
            seen = flat_observed[t]
            acc[seen] += flat_static[t[seen]]
            cnt += seen
    return acc / np.maximum(cnt, 1.0)[:, None], 2 * cnt >= n * n


def _block_factor(dome_width: int, frame_width: int) -> int:
    """Dome texels per axis that one frame pixel spans (a power of two dividing the dome's
    width; 1 when the frame is as fine as the dome or finer)."""
    f = 1
    while 2 * f * frame_width <= dome_width and dome_width % (2 * f) == 0 and (dome_width // 2) % (2 * f) == 0:
        f *= 2
    return f


def _coarse(static: NDArray, mask: NDArray[np.bool_], observed: NDArray[np.bool_], f: int
            ) -> tuple[NDArray, NDArray[np.bool_], NDArray[np.bool_]]:
    """The static dome, mask and observed at the frames' resolution (blocks of f x f texels):
    the solid-angle-weighted mean of the block's observed texels inside the mask (so a frame
    pixel is compared with the dome over its own footprint, not with one texel of it)."""
    if f == 1:
        return np.asarray(static, np.float64), mask, observed & mask
    h, w = mask.shape
    sa = np.broadcast_to(latlong_solid_angles(w, h).reshape(h, -1), (h, w))
    wt = sa * (observed & mask)

    def blocks(a: NDArray) -> NDArray:
        return a.reshape(h // f, f, w // f, f, *a.shape[2:]).sum(axis=(1, 3))

    num = blocks(np.asarray(static, np.float64) * wt[..., None])
    den = blocks(wt)
    st = np.where(den[..., None] > 0, num / np.where(den > 0, den, 1.0)[..., None], 0.0)
    return st, blocks(mask.astype(np.float64)) > 0, den > 0


def _to_fine(idx: NDArray[np.int64], rgb: NDArray[np.float64], f: int, mask: NDArray[np.bool_]
             ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Coarse texels (flat indices at the frames' resolution) and their radiance as the dome's
    texels they cover inside the mask."""
    if f == 1 or idx.size == 0:
        return idx, rgb
    h, w = mask.shape
    row, col = np.divmod(idx, w // f)
    k = np.arange(f)
    r = (row[:, None, None] * f + k[None, :, None]).repeat(f, axis=2)
    c = (col[:, None, None] * f + k[None, None, :]).repeat(f, axis=1)
    fine = (r * w + c).reshape(idx.size, -1)
    keep = mask.reshape(-1)[fine]
    return fine[keep], np.repeat(rgb, f * f, axis=0).reshape(idx.size, f * f, 3)[keep]


def _texel_of(dirs: NDArray[np.float64], width: int, height: int) -> NDArray[np.int64]:
    """Flat dome-texel index of world directions (the static dome's binning)."""
    u, v = world_to_latlong(dirs)
    i = np.clip(np.floor(np.asarray(u) * width).astype(np.int64), 0, width - 1)
    j = np.clip(np.floor(np.asarray(v) * height).astype(np.int64), 0, height - 1)
    return j * width + i


def track_far_field(static: NDArray, mask: NDArray[np.bool_], openings: Sequence[Mapping[str, Any]],
                    images: Sequence[NDArray], world_from_probe: NDArray, frames: Sequence[int] | None = None, *,
                    occluded: Occluder | None = None, tolerance: float = FAR_VARY_TOLERANCE,
                    all_domes: bool = False, observed: NDArray[np.bool_] | None = None) -> FarFieldTrack:
    """Track the far field through lat-long probe frames.

    Parameters
    ----------
    static : (H, W, 3) array
        The static far-field dome (world-aligned lat-long, radiance).
    mask : (H, W) bool
        Directions that can leave the room (the static stage's mask).
    openings : sequence of mappings
        ``corners`` (4, 3) and ``normal_out`` (world) of each cut opening.
    images : sequence of (h, w, 3) arrays
        Lat-long frames in the probe's frame, the same units as ``static``.
    world_from_probe : (F, 4, 4)
    frames : sequence of int, optional
        Frame numbers (default 0 .. F - 1).
    occluded : callable, optional
        Rays against the reconstructed geometry (blocked before the opening).
    tolerance : float
    all_domes : bool
        Keep every frame's dome (an evaluation's), not only the segments' first frames.
    observed : (H, W) bool, optional
        Texels the static capture observed (the confidence texture's ``observed``); the others
        were filled (pull-push) and never enter the ratio: where the take sees them, the frame's
        dome takes its own radiance. None: every texel counts as observed.

    Returns
    -------
    FarFieldTrack
        ``domes``: the dome of each segment's first frame (float32), only where it varies (every
        frame's with ``all_domes``).

    Raises
    ------
    CaptureError
        Frames and poses disagree, a frame is not a lat-long, or static and mask disagree.
    """
    static = np.asarray(static, np.float32)[..., :3]
    mask = np.asarray(mask, bool)
    poses = np.asarray(world_from_probe, np.float64).reshape(-1, 4, 4)
    if poses.shape[0] != len(images):
        raise CaptureError(f"temporal capture: {len(images)} probe frames but {poses.shape[0]} poses")
    if static.shape[:2] != mask.shape:
        raise CaptureError(f"far field: dome {static.shape[:2]} and mask {mask.shape} differ in size")
    frame_numbers = tuple(range(len(images))) if frames is None else tuple(int(f) for f in frames)
    observed = np.ones_like(mask) if observed is None else np.asarray(observed, bool)
    if observed.shape != mask.shape:
        raise CaptureError(f"far field: observed {observed.shape} and mask {mask.shape} differ in size")
    f = _block_factor(mask.shape[1], np.asarray(images[0]).shape[1]) if len(images) else 1
    coarse = _coarse(static, mask, observed, f)
    ratio, sem, seen, per_frame, kept = _measure_frames(*coarse, openings, images, poses, frame_numbers, occluded)
    ratio = _joint_levels(ratio, kept)
    per_frame = [_to_fine(idx, rgb, f, mask) for idx, rgb in per_frame]
    measured = (seen >= MIN_TEXELS) & np.isfinite(sem)  # sem NaN: too few texels with a static radiance
    ratio = fill_unmeasured(ratio, measured)
    pooled = np.zeros_like(mask)
    if POOL_UNOBSERVED:
        static, pooled = pool_unobserved(static, mask, observed, ratio, per_frame, measured)
    means, static_mean = _frame_means(static, mask, ratio, per_frame)
    noise = float(np.nanmedian(sem[measured])) if measured.any() else 0.0
    med = float(np.median(means))
    change = float(np.max(np.abs(means - med)) / max(abs(med), 1e-12)) if len(means) else 0.0
    bound = tolerance + NOISE_SIGMAS * noise
    varies = bool(measured.any() and change > bound)
    flags = ("never-seen",) if not measured.any() else ("unseen-frames",) if not measured.all() else ()
    segments = (held_far_field_segments(means, frame_numbers, bound) if varies
                else [[frame_numbers[0], frame_numbers[-1]]] if frame_numbers else [])
    domes = {}
    pos = {f: i for i, f in enumerate(frame_numbers)}
    for first in (frame_numbers if all_domes else [s[0] for s in segments] if varies else ()):
        domes[first] = frame_dome(static, mask, ratio[pos[first]], *per_frame[pos[first]])
    steady = None
    if not varies and measured.any() and (abs(med / max(static_mean, 1e-12) - 1.0) > bound or pooled.any()):
        steady = frame_dome(static, mask, np.median(ratio[measured], axis=0), np.zeros(0, np.int64), np.zeros((0, 3)))
    return FarFieldTrack(frames=frame_numbers, ratio=ratio, mean_radiance=means, static_mean=static_mean, seen=seen,
                         measured=measured, varies=varies, max_change=change, noise=noise, segments=segments,
                         flags=flags, domes=domes, steady_dome=steady)


def pool_unobserved(static: NDArray, mask: NDArray[np.bool_], observed: NDArray[np.bool_], ratio: NDArray[np.float64],
                    per_frame: Sequence[tuple[NDArray[np.int64], NDArray[np.float64]]], measured: NDArray[np.bool_]
                    ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """The static dome with the take's view of the texels the static capture never observed.

    Parameters
    ----------
    static : (H, W, 3) array
        The static dome (its unobserved texels filled).
    mask, observed : (H, W) bool
        Directions that can leave the room; texels the static capture observed.
    ratio : (F, 3) float64
        Each frame's level against the static dome.
    per_frame : sequence of (idx, rgb)
        Per frame, the flat texel indices the frame's own radiance replaces and that radiance.
    measured : (F,) bool
        Frames whose level was measured (the others' radiance is not used).

    Returns
    -------
    dome : (H, W, 3) float32
        Observed texels unchanged; the newly seen ones the mean over the measured frames of the
        frame's radiance over its level (per channel); the remaining unobserved texels inside the
        mask filled again from both (:func:`usdibl.spatial.farfield.fill_unobserved`, as the static
        stage fills); 0 outside the mask.
    seen : (H, W) bool
        The newly seen texels.
    """
    h, w = mask.shape
    obs = np.asarray(observed, bool).reshape(-1) & mask.reshape(-1)
    acc, cnt = np.zeros((h * w, 3)), np.zeros(h * w)
    for k, (idx, rgb) in enumerate(per_frame):
        lvl = np.asarray(ratio[k], np.float64)
        if not measured[k] or idx.size == 0 or not np.all(lvl > 0):
            continue
        new = ~obs[idx]
        np.add.at(acc, idx[new], np.maximum(np.asarray(rgb, np.float64)[new], 0.0) / lvl)
        np.add.at(cnt, idx[new], 1.0)
    seen = cnt > 0
    if not seen.any():
        return np.asarray(static, np.float32), seen.reshape(h, w)
    base = np.asarray(static, np.float64)[..., :3].reshape(-1, 3).copy()
    base[seen] = acc[seen] / cnt[seen, None]
    known = (obs | seen).reshape(h, w)
    dome = np.where(mask[..., None], fill_unobserved(base.reshape(h, w, 3), known), 0.0)
    return dome.astype(np.float32), seen.reshape(h, w)


def _frame_means(static: NDArray, mask: NDArray[np.bool_], ratio: NDArray[np.float64],
                 per_frame: Sequence[tuple[NDArray[np.int64], NDArray[np.float64]]]) -> tuple[NDArray, float]:
    """Solid-angle-weighted mean luminance over the mask of each frame's dome (:func:`frame_dome`,
    without building it), and of the static dome."""
    h, w = mask.shape
    sa = (np.broadcast_to(latlong_solid_angles(w, h).reshape(h, -1), (h, w)) * mask).reshape(-1)
    rgb = np.asarray(static, np.float64)[..., :3].reshape(-1, 3) * sa[:, None]  # radiance x solid angle
    total = rgb.sum(axis=0)
    sa_sum = float(sa.sum()) or 1.0
    means = np.empty(len(per_frame))
    for k, (idx, meas) in enumerate(per_frame):
        rest = (total - rgb[idx].sum(axis=0)) * ratio[k]
        seen = (np.maximum(meas, 0.0) * sa[idx, None]).sum(axis=0)
        means[k] = float((rest + seen) @ REC709_LUMA) / sa_sum
    return means, float(total @ REC709_LUMA) / sa_sum


def frame_dome(static: NDArray, mask: NDArray[np.bool_], ratio: NDArray[np.float64], idx: NDArray[np.int64],
               meas: NDArray[np.float64]) -> NDArray[np.float32]:
    """One frame's dome (H, W, 3) float32: static x ratio inside the mask, the texels of flat
    indices ``idx`` (the seen ones the ratio does not explain) replaced by the frame's radiance
    ``meas``; 0 outside the mask."""
    h, w = mask.shape
    dome = (np.asarray(static, np.float64)[..., :3] * np.asarray(ratio, np.float64)) * mask[..., None]
    flat = dome.reshape(-1, 3)
    flat[idx] = np.maximum(meas, 0.0)
    return flat.reshape(h, w, 3).astype(np.float32)
