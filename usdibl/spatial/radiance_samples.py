"""Radiance samples: every valid panorama pixel of a static capture as a ray (x_l, w_l, L_l).

Unger et al. (2013), section 5: each pixel is a sample with the point where it was captured,
its direction and its RGB radiance. For a mirror ball the origin is the reflection point on
the sphere (up to one ball radius of parallax from the centre; ``probe.mirrorball.radius_m``),
not the centre; for a lat-long probe it is the probe position.

The mirror ball's rim band and blind cone are not trusted (polar angle from the camera axis
above ``mask_polar_deg``, and bilinear-free here: the pixel centre must lie 1.5 px inside the
silhouette), and no pixel is resampled: each sample is exactly one pixel, its direction and
origin those of the pixel centre, its radiance the pixel divided by the mirror reflectance.

A mirror-ball pixel near the rim is long and thin: at polar angle theta from the camera axis it
spans 1 / cos(theta / 2) times ``sqrt(solid_angle)`` along the ball's radius (3.9 at 150 degrees)
and as much less across (:func:`usdibl.probe.mirrorball.mirrorball_pixel_sides`). ``footprint``
carries each sample's long side, so that a test of "did this pixel also see that light" reaches as
far as the pixel does (:attr:`RadianceSamples.footprint_solid_angle`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights
from ..capture.frames import PixelReport, check_ball_fits, load_probe_frame
from ..capture.manifest import Capture
from ..capture.mask import probe_keep
from ..errors import SettingsError
from ..probe.latlong import latlong_directions, latlong_solid_angles
from ..probe.mirrorball import (mirrorball_origins, mirrorball_pixel_sides, mirrorball_solid_angle, mirrorball_to_world,
                                pixel_to_disc)
from ..probe.resample import DEFAULT_MASK_POLAR_DEG, mask_polar_for

__all__ = ["RadianceSamples", "radiance_samples", "concatenate_samples", "RIM_INSET_PX"]

#: A mirror-ball pixel is a sample only if its centre lies this far inside the ball's silhouette,
#: pixels: the rim pixel mixes ball and background, and the silhouette is known to about a pixel.
RIM_INSET_PX = 1.5
#: A pixel whose keep value (1 - probe.mask) is below this is held out: a half-covered pixel
#: mixes the photographer into the radiance, so only pixels at least half clear give rays.
MASK_KEEP_MIN = 0.5


@dataclass(frozen=True)
class RadianceSamples:
    """N rays: world origins (float64, metres), unit world directions (float32), RGB radiance
    (float32, nits, working space), solid angle each pixel covers (float32, sr) and the
    capture frame index it came from (int32); ``footprint`` (float32, radians, optional): the
    angular length of each pixel's long side (a mirror-ball pixel's radial length; None: square
    pixels, ``sqrt(solid_angle)``)."""

    origins: np.ndarray
    dirs: np.ndarray
    radiance: np.ndarray
    solid_angle: np.ndarray
    frame: np.ndarray
    report: PixelReport = PixelReport()
    footprint: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.origins.shape[0])

    @property
    def footprint_solid_angle(self) -> np.ndarray:
        """The solid angle of a square pixel as long as each sample's pixel (``footprint^2``;
        ``solid_angle`` without a footprint): what a halo test that takes ``sqrt(solid_angle)`` as
        a pixel's width must be given for a pixel stretched along one axis."""
        if self.footprint is None:
            return self.solid_angle
        return np.maximum(np.square(self.footprint), self.solid_angle).astype(np.float32)


def concatenate_samples(parts: Sequence[RadianceSamples]) -> RadianceSamples:
    """One set of samples of several (in order; the pixel reports added)."""
    if not parts:
        raise SettingsError("no radiance samples to concatenate (no frames selected)")
    foot = None
    if any(p.footprint is not None for p in parts):
        foot = np.concatenate([p.footprint if p.footprint is not None else np.sqrt(p.solid_angle) for p in parts])
    return RadianceSamples(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                             ("origins", "dirs", "radiance", "solid_angle", "frame")),
                           report=sum((p.report for p in parts), PixelReport()),
                           footprint=None if foot is None else foot.astype(np.float32))


def _luminance(rgb: np.ndarray, working_space: str = WORKING_SPACE) -> np.ndarray:
    """Relative luminance of RGB rows in ``working_space`` (that space's own weights)."""
    return rgb @ luminance_weights(working_space).astype(np.float32)


def _frame_samples(capture: Capture, index: int, img: np.ndarray, world_from_probe: np.ndarray, stride: int,
                   mask_polar_deg: float):
    probe = capture.probe
    h, w = img.shape[:2]
    rows = np.arange(stride // 2, h, stride)
    cols = np.arange(stride // 2, w, stride)
    cc, rr = np.meshgrid(cols, rows)
    keep_map = probe_keep(capture, (h, w))  # probe.mask: the hold-out matte (None without one)
    if keep_map is not None:  # a masked pixel (photographer, stand) carries no ray
        kept = keep_map[rr, cc] >= MASK_KEEP_MIN
        rr, cc = rr[kept], cc[kept]
    if probe.projection == "mirrorball":
        mb = probe.mirrorball
        x, y = pixel_to_disc(cc, rr, mb.center_px, mb.radius_px)
        r_lim = max(0.0, 1.0 - RIM_INSET_PX / mb.radius_px)
        inside = x * x + y * y <= r_lim * r_lim
        x, y, rr, cc = x[inside], y[inside], rr[inside], cc[inside]
        dirs = mirrorball_to_world(x, y, mb.distance_over_radius)
        keep = dirs[:, 2] >= np.cos(np.radians(mask_polar_for(mb, mask_polar_deg)))
        x, y, rr, cc, dirs = x[keep], y[keep], rr[keep], cc[keep], dirs[keep]
        origins = mirrorball_origins(x, y, mb.radius_m or 0.0, mb.distance_over_radius)
        sa = mirrorball_solid_angle(x, y, (stride / mb.radius_px) ** 2, mb.distance_over_radius)
        foot = mirrorball_pixel_sides(x, y, stride / mb.radius_px, mb.distance_over_radius)[0]
        radiance = img[rr, cc] / np.asarray(mb.reflectance, dtype=np.float32)
    else:
        d = latlong_directions(w, h, np.float64)
        dirs = d[rr, cc].reshape(-1, 3)
        origins = np.zeros_like(dirs)
        sa = np.broadcast_to(latlong_solid_angles(w, h), (h, w))[rr, cc].reshape(-1) * stride * stride
        radiance = img[rr, cc].reshape(-1, 3)
        foot = None  # square enough: the halo reach stays sqrt(solid angle), as before
    rot = world_from_probe[:3, :3]
    dirs_world = dirs @ rot.T
    dirs_world /= np.linalg.norm(dirs_world, axis=1, keepdims=True)
    origins_world = origins @ rot.T + world_from_probe[:3, 3]
    return (origins_world, dirs_world.astype(np.float32), radiance.astype(np.float32), np.asarray(sa, np.float32),
            None if foot is None else np.asarray(foot, np.float32))


def radiance_samples(capture: Capture, *, frames: Sequence[int] | None = None, stride: int = 1,
                     min_luminance_percentile: float | None = None, pixel_policy: str = "keep-negative",
                     working_space: str = WORKING_SPACE,
                     mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG) -> RadianceSamples:
    """Radiance samples of a static capture's probe frames.

    Parameters
    ----------
    frames : sequence of int, optional
        Positions in ``capture.probe.frames``; default all.
    stride : int
        Take every ``stride``-th pixel in each image axis (speed against density).
    min_luminance_percentile : float, optional
        Keep only samples at or above this luminance percentile (per frame), e.g. 99 for the
        bright rays that reveal light sources.
    pixel_policy : str
        Default ``keep-negative``: sensor noise stays unbiased in the averages built from the
        samples (non-finite pixels are still repaired and counted).
    working_space : str
        Colour space the radiance is converted to; the percentile selection uses its
        luminance weights.

    Raises
    ------
    SettingsError
        A stride below 1 or a percentile outside [0, 100] (also a ``ValueError``).
    """
    if stride < 1:
        raise SettingsError(f"stride must be >= 1, got {stride}")
    if min_luminance_percentile is not None and not 0 <= min_luminance_percentile <= 100:
        raise SettingsError(f"percentile must be in [0, 100], got {min_luminance_percentile}")
    indices = list(range(len(capture.probe.frames))) if frames is None else list(frames)
    poses = capture.probe.world_from_probe()
    parts = []
    shape = None
    for i in indices:
        img, report, _ = load_probe_frame(capture, i, pixel_policy, working_space, shape)
        if shape is None:
            shape = img.shape[:2]
            if capture.probe.projection == "mirrorball":
                check_ball_fits(capture, shape)
        o, d, L, sa, foot = _frame_samples(capture, i, img, poses[i], stride, mask_polar_deg)
        if min_luminance_percentile is not None and len(L):
            lum = _luminance(L, working_space)
            keep = lum >= np.percentile(lum, min_luminance_percentile)
            o, d, L, sa = o[keep], d[keep], L[keep], sa[keep]
            foot = None if foot is None else foot[keep]
        parts.append(RadianceSamples(o, d, L, sa, np.full(len(o), i, np.int32), report, foot))
    return concatenate_samples(parts)
