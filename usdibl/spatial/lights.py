"""Area lights from the focal volume: seeds, region growing, PCA, emitter plane, shape, texture.

Unger et al. (2013), section 5: light sources show up in the focal volume as high-intensity
cones converging on the light. Threshold, region-grow from a seed on the cone, take the PCA of
the segmented voxels (the strongest component is the cone axis), and put a plane orthogonal to
it at the apex, sized to the light's extent. This module implements that pipeline and makes
each step measurable (what was found, and why).

Pipeline (per region, brightest seed first)
-------------------------------------------
Each step is a module of :mod:`usdibl.spatial.light_extraction` (named after it below), with its
tuning numbers as named constants there; :func:`extract_lights` runs them in order.

1. **Threshold** (``threshold``): tau chosen per scene from the data (``threshold_method``
   "auto": an energy-weighted Otsu split and the pixel gap between walls and lights in log
   luminance of the radiance samples, or of the voxels without samples); "percentile" is the
   old ``threshold_factor * percentile(Y_voxel, threshold_percentile)``; ``threshold``
   overrides both in nits. How it was chosen is ``stats["threshold_choice"]``.
2. **Seeds** (``seeds``): 26-neighbourhood local maxima of voxel luminance above ``tau`` that are
   *photo-consistent* (coefficient of variation of the crossing rays' luminance at most
   ``max_cv``, at least ``min_count`` rays): a voxel on an emitter is crossed by rays that all
   see the emitter, a voxel in a cone by a mixture. Or user seeds (world points, snapped to the
   brightest voxel within ``seed_snap_voxels``).
   **Ray-convergence seeds** (``ray_seeds``), after every region of those seeds is grown: a lamp
   about two voxels across half covers its voxels, so they are not photo-consistent; a bright
   local maximum outside every region is a seed when the bright rays (>= tau) of most capture
   positions that have a ray there pass within 1.5 voxels of it and meet within a voxel of it
   (flag ``ray-seed``; how each light's seed was found is appended to its threshold provenance).
3. **Region growing** (``regions``), 26-connected, over voxels with luminance >= ``max(tau, region_relative *
   Y_seed)`` not claimed by an earlier (brighter) region.
4. **PCA** (``pca``) of the region's voxel centres weighted by luminance, with each voxel counted as a
   uniform cube (``+ h^2 / 12`` on the diagonal), so a one-voxel layer has eigenvalue h^2 / 12
   and no region is rank-deficient. The eigenvalues (descending) and the cone axis are recorded.
5. **Emitter plane at the apex** (``plane``, ``fit_rays``, ``fit_volume``): the plane in which the rays through the region agree best.
   With radiance samples: the rays passing within ``R`` of the region's photo-consistent core
   (``R`` = 3/4 of the core's largest extent + 3 voxels) are intersected with a candidate plane,
   their hits binned (two grids staggered by half a cell), and the within-cell share of the
   luminance variance is minimised: an offset scan along each start normal (the cone axis, the
   other PCA axes of region and core, the mean bright-ray direction) and Nelder-Mead over two
   tilts and the offset (cell = one voxel), then refined with half-voxel cells, and last with the
   window shrunk to the fitted light (its edges only). On the emitter the rays of every capture
   position meet the same spot; off it bright and dark rays interleave: it is the narrowest,
   sharpest cross-section of the converging cones. The plane orthogonal to the PCA axis itself
   is *not* used as the emitter: with probes on one side of a ceiling light the bright region is
   a sheared double pyramid whose strongest component leans towards the probes (32 degrees off
   the key light's normal in the sample room). Without samples: the plane that maximises the
   squared luminance gradient of the volume sampled on it (Tenengrad), from the PCA axes and 32
   directions of a hemisphere.
6. **Shape and extent** (``shape``) from the rays that hit the plane from its front (or, without samples,
   from the volume's cross-section on it, at a quarter voxel): "bright" = luminance >=
   ``bright_relative * Y_seed``; rays within 5 % of that threshold straddle an edge and are
   left out. The rectangle's in-plane rotation minimises the trimmed (0.5-99.5 %) bounding-box
   area of the bright hits; its four edges minimise the misclassified hits (bright outside + dark
   inside), edge by edge, so an edge sits midway between the outermost bright and the innermost
   dark hit. A disk (radius by the same 1D criterion) and a sphere (centre nearest to all bright
   rays, radius by the criterion on ray-to-centre distances) are fitted to the same rays.
   Residual = misclassified rays / bright rays; the smallest wins (ties: rect, disk, sphere); a
   region whose best residual is ``max_residual`` or more is not an emitter and is skipped.
   Without samples, a sphere is chosen iff the region is isotropic (smallest / largest
   eigenvalue >= 1/4).
7. **Texture and radiance** (``texture``): the samples whose pixel footprint lies wholly inside the rectangle
   (half-diagonal from the solid angle and the nearest sample of the same frame, so the long,
   thin lat-long pixels near a pole count at their full length) are binned into a float32
   texture of about ``texture_samples_per_texel`` samples per texel, in the UsdLux RectLight
   orientation (row 0 at local +Y, column 0 at local +X: seen from the lit side the image reads
   upright and unmirrored); samples more than 15 % off the median of their 3 x 3 texel
   neighbourhood (mis-tracked rays grazing an edge) are dropped, and empty texels take the
   nearest filled texel. The mean radiance is the texel mean.
8. **Energy and bookkeeping** (``energy``): the share of the captured energy (sum over all samples of
   luminance x solid angle) carried by the rays that hit the light; lights below
   ``min_energy_share`` are skipped. All regions are grown first (so each fit sees its
   neighbours as "not this light"), then fitted brightest first; a light claims the rays it
   explains, so a later seed in the same cone cannot fit it again, and a candidate whose plane
   and footprint overlap an accepted light is merged into it (its seed is recorded).
9. **Where it is** (``converge``, ``room``, ``merge``): a light whose rays do not converge on it
   (parallel rays: the sun, a bright sky through an opening; the regression of the rays'
   directions on their origins) is not a light: its rays are returned as the far field's
   (``LightExtraction.far_field``); a light outside ``room_bounds`` is dropped; coplanar rect
   fragments that touch are joined into one light. A disk that faces the capture positions and
   is explained nearly as well by a sphere is a sphere (``shape.prefer_sphere``).

Degenerate regions
------------------
- one voxel: a SphereLight of the voxel's volume (radius (3 / (4 pi))^(1/3) h), flagged
  ``point-like``;
- a line of voxels without samples: skipped (the plane's rotation about the line is undetermined);
- a one-voxel-thick plane: a RectLight of the slab's size;
- two touching lights of different radiance: two lights (the brighter one claims its voxels and
  rays first); of equal radiance: one light (they are indistinguishable);
- a region touching the grid border: fitted, flagged ``border`` (its extent may be truncated).

Notes
-----
Lights are :class:`usdibl.spatial.light.AreaLight`.
Frames: every position and direction is in world space (metres); a light's frame has local +X
along its width, +Y along its height and emits along local -Z (``normal`` is the emission
direction, towards the capture positions): ``world_from_light`` has columns (x_axis, y_axis,
-normal, centre).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.

Tenenbaum, J. M. (1970). Accommodation in computer vision. PhD thesis, Stanford (gradient
energy focus measure).

Nelder, J. A., Mead, R. (1965). A simplex method for function minimization. The Computer
Journal 7(4), 308-313.
"""
from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import VolumeError
from .focal_volume import FocalVolume
from .light import AreaLight
from .light_extraction.converge import MIN_CONVERGENCE
from .light_extraction.crop import CROP_PAD_VOXELS, Crop, crop_bounds
from .light_extraction.energy import FAR_FIELD_CLAIM, accept_lights, volume_only_shares
from .light_extraction.flux import UNRESOLVED_PX as FLUX_UNRESOLVED_PX
from .light_extraction.merge import merge_fragments
from .light_extraction.pca import region_pca
from .light_extraction.rays import SampleSet
from .light_extraction.ray_seeds import RAY_SEED_MAX_VOXELS, ray_seeds
from .light_extraction.regions import grow_regions
from .light_extraction.seeds import find_seeds
from .light_extraction.settings import SHAPES, LightExtraction, LightSettings, SkippedRegion
from .light_extraction.texture import texel_to_light_local
from .light_extraction.threshold import (choose_threshold, describe_choice, luminance_threshold, volume_weights,
                                         voxel_consistency, voxel_luminance)

__all__ = [
    "LightSettings",
    "SkippedRegion",
    "LightExtraction",
    "extract_lights",
    "voxel_luminance",
    "voxel_consistency",
    "luminance_threshold",
    "region_pca",
    "texel_to_light_local",
    "SHAPES",
]

log = logging.getLogger(__name__)

#: With user seeds the dense window also covers the voxels above this percentile of luminance
#: (a user seed may sit below tau; 99: the brightest percent is where the lights are).
USER_SEED_CROP_PERCENTILE = 99.0


def _user_seed_voxels(volume: FocalVolume, settings: LightSettings) -> list[NDArray]:
    """Grid indices of the user seeds (clipped to the grid)."""
    grid = volume.grid
    h = grid.voxel_size
    return [np.clip(np.floor((np.asarray(s) - np.asarray(grid.bounds_min)) / h).astype(np.int64), 0,
                    np.asarray(grid.dims) - 1) for s in settings.seeds]


def _window(volume: FocalVolume, y_all: NDArray, tau: float, settings: LightSettings) -> Crop | None:
    """The dense window around the voxels above tau (and the user seeds), or None when empty."""
    crop_thr = tau if not settings.seeds else min(tau, float(np.percentile(y_all, USER_SEED_CROP_PERCENTILE)))
    bounds = crop_bounds(volume, y_all, crop_thr, _user_seed_voxels(volume, settings),
                         CROP_PAD_VOXELS + settings.seed_snap_voxels)
    return None if bounds is None else Crop(volume, *bounds, y_all)


def _sample_set(samples: Any | None, weights: NDArray) -> SampleSet | None:
    """The samples prepared once, or None (none given, or none at all)."""
    smp = SampleSet(samples, weights) if samples is not None else None
    return None if smp is None or len(smp) == 0 else smp


#: A light is flagged unsure ("light_or_bright_wall") when its shape explains less than 70 % of
#: its bright rays (residual >= 0.3: the accepted limit is 0.5).
UNSURE_RESIDUAL = 0.3


#: A light spanning fewer pixels than this in its nearest view is flagged "unresolved" (defined,
#: with the family's numbers, in :mod:`usdibl.spatial.light_extraction.flux`, which also takes
#: such a light's radiance from its pixels' flux).
UNRESOLVED_PX = FLUX_UNRESOLVED_PX


def _annotated(x: AreaLight, provenance: str) -> AreaLight:
    """The light with ``custom`` threshold provenance and, where the fit is doubtful, ``unsure``
    tokens and their reasons (the lights writer puts them on the prim)."""
    unsure, why = [], []
    if x.fit_residual >= UNSURE_RESIDUAL:
        unsure.append("light_or_bright_wall")
        why.append(f"its {x.shape} explains only {1 - x.fit_residual:.0%} of its bright rays")
    if "plane-facing-view" in x.flags:
        unsure.append("position_uncertain")
        why.append("the rays' parallax does not fix its plane (it faces the mean view)")
    r = x.residuals
    if x.shape in ("disk", "sphere") and {"disk", "sphere"} <= set(r) and max(r["disk"], r["sphere"]) <= 2 * min(
            r["disk"], r["sphere"]):
        unsure.append("sphere_or_disk")
        why.append(f"disk and sphere explain its rays alike (residuals {r['disk']:.3f}, {r['sphere']:.3f})")
    px = x.stats.get("resolution_px")
    if px is not None and px < UNRESOLVED_PX:
        unsure.append("unresolved")
        where = f"it spans {px:.1f} pixels of its nearest view ({x.stats.get('nearest_view_m', 0.0):.1f} m away): "
        if "moment-size" in x.flags:   # placed and sized by its views' image moments (light_extraction.flux)
            why.append(where + "its centre and size come from its views' image moments and its shape from how its "
                       "flux follows the viewing angle, not from the rays' edges")
        else:
            why.append(where + "its size, shape and facing are not fixed by the rays, only its power (radiance x area)")
    cov = x.stats.get("coverage") or {}
    if "levelled-by-coverage" in x.flags and cov.get("plane") == "tilted-level":
        unsure.append("plane_levelled")
        why.append(f"its rays' plane came out {cov.get('turned_deg', 0.0):.0f} degrees off the room axis, where its "
                   f"views' coverage areas disagree (spread {cov.get('fitted_spread', float('nan')):.2f}); turned "
                   f"onto the axis plane, where they agree (spread {cov.get('spread', float('nan')):.2f})")
    conv = x.stats.get("convergence") or {}
    if conv.get("ratio") is not None and conv["ratio"] < 2 * MIN_CONVERGENCE:
        unsure.append("light_or_far_source")
        why.append(f"its rays barely converge (k x distance {conv['ratio']:.2f})")
    seed = x.custom.get("seed_provenance")
    custom = {**x.custom, "threshold_provenance": provenance + (f"; seed: {seed}" if seed else "")}
    if unsure:
        custom.update({"unsure": unsure, "unsure_reason": "; ".join(why)})
    return replace(x, custom=custom)


def _regions(crop: Crop, tau: float, settings: LightSettings, smp: SampleSet | None,
             skipped: list[SkippedRegion], stats: dict[str, Any]) -> list:
    """Steps 2 - 4: the regions of the photo-consistent (or user) seeds, then those of the
    ray-convergence seeds outside them (small lamps: bright rays that meet)."""
    seeds = find_seeds(crop, tau, settings, skipped)
    stats["seeds"] = len(seeds)
    candidates = grow_regions(crop, seeds, tau, settings, skipped)
    late = ray_seeds(crop, tau, settings, smp)
    stats["ray_seeds"] = len(late)
    return candidates + grow_regions(crop, [(loc, False, how) for loc, how in late], tau, settings, skipped,
                                     first_id=len(candidates) + 1, max_voxels=RAY_SEED_MAX_VOXELS)


def extract_lights(volume: FocalVolume, samples: Any | None = None,
                   settings: LightSettings = LightSettings(), *, weights: ArrayLike | None = None
                   ) -> LightExtraction:
    """Find the area lights of a focal volume (Unger et al. 2013, section 5).

    Parameters
    ----------
    volume : FocalVolume
    samples : RadianceSamples, optional
        The rays the volume was built from (all of them: the energy share is relative to their
        total). With them the emitter plane, extent, shape and texture come from the rays; without
        them, from the volume alone (voxel resolution; ``sample_count`` 0, ``energy_share`` the
        share of the candidates' total luminance x projected area).
    settings : LightSettings
    weights : (3,) array_like, optional
        Luminance weights (R, G, B) of the voxel means and the rays: by default those the
        volume's luminance variance was accumulated with
        (:data:`usdibl.spatial.focal.kernel.KERNEL_LUMINANCE_WEIGHTS`); both must agree.

    Returns
    -------
    LightExtraction
        Lights (:class:`~usdibl.spatial.light.AreaLight`, provenance "extracted") sorted by
        energy share (descending), and every seed or region that was skipped, with the reason
        (also logged at INFO).

    Raises
    ------
    VolumeError
        Not a FocalVolume, or the bright part of the volume is too large to hold densely.

    Notes
    -----
    See the module docstring for the pipeline and the degenerate cases. Deterministic: the same
    inputs give the same lights in the same order.

    References
    ----------
    Unger et al. (2013), section 5; Tenenbaum (1970); Nelder & Mead (1965).
    """
    if not isinstance(volume, FocalVolume):
        raise VolumeError(f"extract_lights needs a FocalVolume, got {type(volume).__name__}")
    if len(volume) == 0:
        return LightExtraction((), (), float(settings.threshold or 0.0), {"voxels": 0, "seeds": 0, "regions": 0})
    w = volume_weights(weights)
    y_all = voxel_luminance(volume, w)                                     # 1. threshold
    smp = _sample_set(samples, w)
    tau, choice = choose_threshold(y_all, settings, smp)
    stats: dict[str, Any] = {"voxels": len(volume), "threshold": tau, "threshold_choice": choice}
    log.info("light threshold %.4g nits (%s)", tau, choice["method"])
    crop = _window(volume, y_all, tau, settings)
    if crop is None:
        return LightExtraction((), (), tau, {**stats, "seeds": 0, "regions": 0},
                               None if smp is None else np.zeros(0, np.int64))
    skipped: list[SkippedRegion] = []
    candidates = _regions(crop, tau, settings, smp, skipped, stats)       # 2. seeds, 3. regions, 4. PCA
    accepted = accept_lights(crop, candidates, smp, settings, skipped, tau)    # 5.-7. fits, 8. energy
    accepted, joined = merge_fragments(accepted, crop.h, w, settings.texture_max_res)   # one light, not fragments
    if smp is None:
        accepted = volume_only_shares(accepted, settings, skipped, w)
    stats["merged_fragments"] = joined
    lights = sorted((_annotated(x, describe_choice(choice)) for x in accepted),
                    key=lambda x: (-x.energy_share, tuple(np.round(x.centre, 9))))
    stats.update({"regions": len(candidates), "lights": len(lights), "skipped": len(skipped),
                  "outside_room": sum(s.reason.startswith("outside the room") for s in skipped),
                  "far_field_regions": sum(s.reason.startswith("far field") for s in skipped)})
    far = None
    if smp is not None:
        far = np.flatnonzero(smp.claimed == FAR_FIELD_CLAIM).astype(np.int64)
        stats.update({"samples": len(smp), "captured_energy": smp.total_energy, "far_field_rays": int(far.size),
                      "far_field_energy_share": float(smp.energy[far].sum() / smp.total_energy)
                      if smp.total_energy > 0 else 0.0})
    log.info("extracted %d light(s) from %d region(s) (threshold %.4g nits, %d seeds)", len(lights),
             len(candidates), tau, stats["seeds"] + stats["ray_seeds"])
    return LightExtraction(tuple(lights), tuple(skipped), tau, stats, far)
