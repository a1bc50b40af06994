"""Step 8, energy and bookkeeping: which fitted lights are kept, merged or skipped, and why.

A light carries the share of the captured energy (sum over all samples of luminance x solid
angle) of the rays that hit it; lights below ``min_energy_share`` are skipped. Regions are
fitted brightest first; a light claims the rays it explains, so a later seed in the same cone
cannot fit it again, and a candidate whose plane and footprint overlap an accepted light is
merged into it (its seed is recorded). A light whose rays do not converge on it (parallel: the
sun, a sky through an opening; :mod:`.converge`) is not a light: its rays are the far field's
(``claimed`` -1); a light outside the room's box is dropped. Without samples the share is of
the candidates' total luminance x projected area.

Small lamps (:func:`small_lamp`, switch :data:`SMALL_LAMPS`): the issue counts a light of 1 % of
the *lights'* energy (power, pi x luminance x area), and where the walls carry most of what the
probes capture a 5 % lamp is under 1 % of the captured energy. A light under ``min_energy_share``
is kept, flagged ``small-lamp``, when its own fit says lamp: bright well above the threshold (a
wall patch lit by a lamp barely crosses it), resolved (an unresolved fit's extent is not
measured), its shape explaining its bright rays and its centre outside every accepted light (a
fragment of one lies inside it); once all regions are fitted, it stays when its power is at least
``min_energy_share`` of all the accepted lights' (``stats["power_share"]``).
"""
from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..light import AreaLight
from .converge import MIN_CONVERGENCE, convergence
from .crop import Crop
from .fit import fit_candidate
from .flux import UNRESOLVED_PX
from .rays import SampleSet
from .regions import Candidate
from .room import ROOM_TOLERANCE_M, outside_room
from .settings import LightSettings, SkippedRegion
from .threshold import volume_weights

__all__ = ["duplicate_of", "power_proxy", "accept_lights", "volume_only_shares", "small_lamp", "light_power",
           "FAR_FIELD_CLAIM", "SMALL_LAMPS"]

log = logging.getLogger("usdibl.spatial.lights")

#: Two planar lights are the same plane when their normals are within 20 degrees and one's
#: centre lies within 2 voxels of the other's plane (a light fitted twice from two seeds of one
#: cone differs by a few degrees and a voxel at most).
DUPLICATE_NORMAL_DEG = 20.0
DUPLICATE_PLANE_VOXELS = 2

#: ``SampleSet.claimed`` of a ray that belongs to the far field (bright, converging nowhere).
FAR_FIELD_CLAIM = -1

#: Keep a light under ``min_energy_share`` of the captured energy when its fit's evidence says
#: lamp and it carries that share of the lights' power (:func:`small_lamp`; docs/spatial_family.md,
#: "Small lamps by the fit's evidence"; on: full-size seeds 10 and 17 meet every target with it,
#: 3 -> 4 and 1 -> 4, and on the quick family 0 - 23 no other room's lights change).
SMALL_LAMPS = True
#: Its luminance over the scene's threshold: on the family (full-size seeds 1, 2, 10, 11, 13, 17,
#: 20 and the quick 0 - 23, lights only) the dimmest lamp found is 3.4 x (full seed 20's 1.9 %
#: panel), the small lamps kept 6.1 - 16.2 x; the lit region that is no lamp 1.8 x (quick seed
#: 17, 0.35 m from its ball); 2.5 lies between (their geometric mean).
SMALL_MIN_CONTRAST = 2.5
#: Its chosen shape's residual (misexplained share of its bright rays): the same family's small
#: lamps kept 0.04 - 0.20, the fits under the bar that match nothing 0.35 - 0.49 (quick 17's lit
#: region, full seed 2's fragment of its ball, quick 17's 6.7 % fit 6 cm off its panel).
SMALL_MAX_RESIDUAL = 0.3
#: An unresolved fit (under :data:`.flux.UNRESOLVED_PX`) is a small lamp too when its views' image
#: moments placed and sized it (flag ``moment-size``: :mod:`.flux`, "Size from the moments") and
#: it spans at least this many pixels: under about two a pixel holds both of its edges and the
#: pixel's own variance (p^2 / 12) is most of its image's. On the family the unresolved lamps
#: fitted at their place span 2.7 - 2.8 px (full seed 11), the unresolved fits that match nothing
#: or lie 11 cm off 1.6 - 1.8 px (full seed 2's fragment, quick seeds 11 and 17; HA8's table).
SMALL_MOMENT_MIN_PX = 2.2


def duplicate_of(light: AreaLight, accepted: Sequence[AreaLight], h: float) -> int | None:
    """Index of an accepted light this one duplicates: centres closer than half the smaller
    radius plus a voxel, or the same plane (normals within 20 degrees, centre within 2 voxels of
    the plane) with the centre inside the footprint (plus a voxel)."""
    for i, a in enumerate(accepted):
        d = light.centre - a.centre
        if float(np.linalg.norm(d)) < 0.5 * min(light.radius, a.radius) + h:
            return i
        if "sphere" in (a.shape, light.shape):
            continue
        if abs(float(np.dot(light.normal, a.normal))) < math.cos(math.radians(DUPLICATE_NORMAL_DEG)):
            continue
        if abs(float(np.dot(d, a.normal))) > DUPLICATE_PLANE_VOXELS * h:
            continue
        lx, ly = float(np.dot(d, a.x_axis)), float(np.dot(d, a.y_axis))
        if a.shape == "rect":
            if abs(lx) <= 0.5 * a.width + h and abs(ly) <= 0.5 * a.height + h:
                return i
        elif math.hypot(lx, ly) <= a.radius + h:
            return i
    return None


def power_proxy(x: AreaLight, weights: ArrayLike | None = None) -> float:
    """Luminance x projected area (the volume-only stand-in for the captured energy)."""
    y = float(np.asarray(x.radiance) @ volume_weights(weights))
    projected = math.pi * x.radius ** 2 if x.shape in ("disk", "sphere") else x.width * x.height
    return max(y, 0.0) * projected


def _where_it_is(light: AreaLight, cand: Candidate, ray_idx: NDArray | None, smp: SampleSet | None,
                 settings: LightSettings, skipped: list[SkippedRegion]) -> dict | None:
    """Whether a fitted light is where a lamp can be: its rays converge on it (else they are far
    field: marked -1 in ``smp.claimed``) and it lies inside the room: its convergence record (empty
    without samples), or None when rejected (recorded in ``skipped``)."""
    seed_t = tuple(float(x) for x in cand.seed_world)
    where = np.round(cand.seed_world, 3).tolist()
    n_vox = int(cand.loc.shape[0])
    conv: dict = {}
    if ray_idx is not None and smp is not None and len(ray_idx):
        conv = convergence(smp.o[ray_idx], smp.d[ray_idx], light.centre)
        if not conv["converges"]:
            smp.claimed[ray_idx] = FAR_FIELD_CLAIM
            reason = (f"far field: its {len(ray_idx)} rays do not converge in the room (k x distance "
                      f"{conv['ratio']:.2f} < {MIN_CONVERGENCE:g}; parallel rays: a distant source)")
            skipped.append(SkippedRegion(seed_t, reason, light.energy_share, n_vox))
            log.info("region %d at %s: %s", cand.region_id, where, reason)
            return None
    out = outside_room(light, settings.room_bounds)
    if out > ROOM_TOLERANCE_M:
        reason = f"outside the room: its centre is {out:.2f} m beyond the room's bounds"
        skipped.append(SkippedRegion(seed_t, reason, light.energy_share, n_vox))
        log.info("region %d at %s: %s; dropped", cand.region_id, where, reason)
        return None
    return conv


def light_power(x: AreaLight) -> float:
    """pi x luminance x area (a sphere's surface): the light's power as the family's truth counts it."""
    return math.pi * max(float(np.asarray(x.radiance, dtype=np.float64) @ volume_weights()), 0.0) * float(x.area)


def _bounding_radius(x: AreaLight) -> float:
    """Radius of the smallest ball about the light's centre that holds it."""
    return 0.5 * math.hypot(x.width, x.height) if x.shape == "rect" else float(x.radius)


def small_lamp(light: AreaLight, accepted: Sequence[AreaLight], tau: float, h: float) -> str | None:
    """Why a light under ``min_energy_share`` of the captured energy is no small lamp, or None when
    its fit says lamp: luminance at least :data:`SMALL_MIN_CONTRAST` x the scene's threshold ``tau``,
    resolved (at least :data:`.flux.UNRESOLVED_PX`), residual at most :data:`SMALL_MAX_RESIDUAL`,
    centre farther than a voxel beyond every accepted light's bounding radius. Its power share is
    judged once all regions are fitted (:func:`accept_lights`)."""
    y = float(np.asarray(light.radiance, dtype=np.float64) @ volume_weights())
    if not y >= SMALL_MIN_CONTRAST * tau:
        return f"{y / tau if tau > 0 else math.inf:.1f} x the threshold < {SMALL_MIN_CONTRAST:g}"
    px = float(light.stats.get("resolution_px", math.inf))
    if px < UNRESOLVED_PX and not ("moment-size" in light.flags and px >= SMALL_MOMENT_MIN_PX):
        return f"unresolved ({px:.1f} px < {UNRESOLVED_PX:g})"
    if light.fit_residual > SMALL_MAX_RESIDUAL:
        return f"residual {light.fit_residual:.3f} > {SMALL_MAX_RESIDUAL:g}"
    for i, a in enumerate(accepted):
        if float(np.linalg.norm(light.centre - a.centre)) <= _bounding_radius(a) + h:
            return f"its centre lies inside candidate {i + 1}"
    return None


def _power_shares(accepted: list[AreaLight], settings: LightSettings, skipped: list[SkippedRegion]
                  ) -> list[AreaLight]:
    """The accepted lights less the small lamps under ``min_energy_share`` of all their power."""
    power = np.array([light_power(x) for x in accepted])
    total = float(power.sum())
    kept = []
    for x, p in zip(accepted, power):
        if "small-lamp" not in x.flags:
            kept.append(x)
            continue
        share = p / total if total > 0 else 0.0
        if share >= settings.min_energy_share:
            kept.append(replace(x, stats={**x.stats, "power_share": share}))
            log.info("%s: a small lamp, %.2f %% of the lights' power", x.describe(), 100 * share)
            continue
        skipped.append(SkippedRegion(tuple(float(c) for c in x.seed),
                                     f"energy share {x.energy_share:.4f} below min_energy_share "
                                     f"{settings.min_energy_share:g} (a small lamp's evidence, but "
                                     f"{share:.4f} of the lights' power)", x.energy_share, x.region_voxels))
        log.info("%s: %.2f %% of the lights' power; skipped", x.describe(), 100 * share)
    return kept


def _judge(light: AreaLight, cand: Candidate, accepted: list[AreaLight], smp: SampleSet | None,
           settings: LightSettings, h: float, skipped: list[SkippedRegion], tau: float = 0.0) -> AreaLight | None:
    """The fitted light when accepted (a small lamp flagged, :func:`small_lamp`), None when
    rejected (recorded as skipped or merged); ``tau``: the scene's threshold."""
    seed_t = tuple(float(x) for x in cand.seed_world)
    where = np.round(cand.seed_world, 3).tolist()
    n_vox = int(cand.loc.shape[0])
    if light.fit_residual >= settings.max_residual:
        reason = (f"no shape explains its bright rays: best {light.shape} residual {light.fit_residual:.3f} "
                  f">= max_residual {settings.max_residual:g}")
        skipped.append(SkippedRegion(seed_t, reason, light.energy_share, n_vox))
        log.info("region %d at %s: %s; skipped", cand.region_id, where, reason)
        return None
    dup = duplicate_of(light, accepted, h)
    if dup is not None:
        old = accepted[dup]
        accepted[dup] = replace(old, merged_seeds=old.merged_seeds + (seed_t,))
        skipped.append(SkippedRegion(seed_t, f"merged into candidate {dup + 1} ({old.describe()}): same plane "
                                             "and footprint", light.energy_share, n_vox))
        log.info("region %d at %s: duplicate of candidate %d; merged", cand.region_id, where, dup + 1)
        return None
    if smp is not None and light.energy_share < settings.min_energy_share:
        why = "the small-lamp rule is off"
        if SMALL_LAMPS:
            why = small_lamp(light, accepted, tau, h)
            if why is None:
                log.info("region %d at %s: %s: a small lamp by its fit", cand.region_id, where, light.describe())
                return replace(light, flags=tuple(dict.fromkeys((*light.flags, "small-lamp"))))
        skipped.append(SkippedRegion(seed_t, f"energy share {light.energy_share:.4f} below min_energy_share "
                                             f"{settings.min_energy_share:g} ({why})", light.energy_share, n_vox))
        log.info("region %d at %s: %s below min_energy_share %g (%s); skipped", cand.region_id, where,
                 light.describe(), settings.min_energy_share, why)
        return None
    return light


def accept_lights(crop: Crop, candidates: Sequence[Candidate], smp: SampleSet | None, settings: LightSettings,
                  skipped: list[SkippedRegion], tau: float | None = None) -> list[AreaLight]:
    """Fit the regions in order (brightest first); an accepted light claims the rays it explains;
    last, the small lamps under ``min_energy_share`` of the lights' power are dropped. ``tau``:
    the scene's threshold (:func:`small_lamp`); without it the lowest region threshold."""
    accepted: list[AreaLight] = []
    if tau is None:
        tau = min((float(c.thr) for c in candidates), default=0.0)
    for cand in candidates:
        seed_t = tuple(float(x) for x in cand.seed_world)
        where = np.round(cand.seed_world, 3).tolist()
        n_vox = int(cand.loc.shape[0])
        result = fit_candidate(crop, cand, smp, settings)
        if isinstance(result, str):
            skipped.append(SkippedRegion(seed_t, result, None, n_vox))
            log.info("region %d at %s (%d voxels): %s; skipped", cand.region_id, where, n_vox, result)
            continue
        light, ray_idx = result
        if light.fit_residual < settings.max_residual:
            conv = _where_it_is(light, cand, ray_idx, smp, settings, skipped)
            if conv is None:
                continue
            light = replace(light, stats={**light.stats, "convergence": conv})
        light = _judge(light, cand, accepted, smp, settings, crop.h, skipped, float(tau))
        if light is None:
            continue
        if ray_idx is not None and smp is not None:
            smp.claimed[ray_idx] = len(accepted) + 1
        accepted.append(light)
        log.info("region %d at %s (%d voxels): %s, residual %.3f, flags %s", cand.region_id, where, n_vox,
                 light.describe(), light.fit_residual, list(light.flags))
    return _power_shares(accepted, settings, skipped)


def volume_only_shares(accepted: list[AreaLight], settings: LightSettings, skipped: list[SkippedRegion],
                       weights: ArrayLike | None = None) -> list[AreaLight]:
    """Without samples: each light's share of the lights' total luminance x projected area;
    lights below ``min_energy_share`` are skipped."""
    if not accepted:
        return accepted
    proxy = np.array([power_proxy(x, weights) for x in accepted])
    total = float(proxy.sum())
    kept = []
    for x, p in zip(accepted, proxy):
        share = p / total if total > 0 else 0.0
        x = replace(x, energy_share=float(share))
        if share < settings.min_energy_share:
            skipped.append(SkippedRegion(tuple(float(c) for c in x.seed),
                                         f"energy share {share:.4f} below min_energy_share "
                                         f"{settings.min_energy_share:g}", float(share), x.region_voxels))
            log.info("%s: below min_energy_share; skipped", x.describe())
            continue
        kept.append(x)
    return kept
