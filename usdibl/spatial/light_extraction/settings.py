"""Settings and results of light extraction: what the user tunes and what comes back.

:class:`LightSettings` holds the thresholds a user may want to change (the internal tuning
numbers of each step are named constants in the step's module); :class:`LightExtraction` holds
the lights (:class:`usdibl.spatial.light.AreaLight`), the skipped regions and the threshold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from ...errors import VolumeError
from ..light import LIGHT_SHAPES, AreaLight

__all__ = ["SHAPES", "LightSettings", "SkippedRegion", "LightExtraction"]

#: Light shapes the extraction may choose, in tie-break order.
SHAPES = LIGHT_SHAPES


@dataclass(frozen=True)
class LightSettings:
    """Parameters of :func:`usdibl.spatial.lights.extract_lights`.

    Attributes
    ----------
    threshold_factor, threshold_percentile : float
        Seed / region threshold ``tau = factor * percentile(voxel luminance)`` (default 100 x
        the 90th percentile: a light is two orders of magnitude above what most of the volume
        holds).
    threshold : float, optional
        Absolute luminance threshold in nits; overrides the two above.
    region_relative : float
        Region growing keeps voxels >= ``max(tau, region_relative * Y_seed)``.
    bright_relative : float
        A ray (or cross-section point) is "bright" at >= ``bright_relative * Y_seed``: 0.5 puts
        the edge where a pixel is half covered, i.e. at its centre.
    max_cv : float
        Largest coefficient of variation of a seed voxel's rays (photo-consistency).
    min_count : int
        Fewest rays crossing a seed voxel.
    min_energy_share : float
        Keep a light only if it carries at least this share of the captured energy.
    max_residual : float
        Skip a region whose best shape misexplains this share of its bright rays or more (not
        an emitter: e.g. a user seed in a cone, or empty space).
    seeds : sequence of (x, y, z)
        User seeds in world space; when given, no automatic seeds are used.
    seed_snap_voxels : int
        A user seed moves to the brightest voxel within this many voxels.
    shapes : sequence of str
        Shapes to consider (subset of :data:`SHAPES`).
    texture_max_res : int
        Largest texture edge, texels.
    texture_samples_per_texel : float
        Target samples per texel (sets the texture resolution).
    max_regions : int
        Stop after this many regions (brightest first).
    max_rays : int
        Rays used by the plane search per light (deterministic subsample; the fits use all).
    """

    threshold_factor: float = 100.0
    threshold_percentile: float = 90.0
    threshold: float | None = None
    region_relative: float = 0.5
    bright_relative: float = 0.5
    max_cv: float = 0.25
    min_count: int = 8
    min_energy_share: float = 0.01
    max_residual: float = 0.5
    seeds: tuple[tuple[float, float, float], ...] = ()
    seed_snap_voxels: int = 3
    shapes: tuple[str, ...] = SHAPES
    texture_max_res: int = 64
    texture_samples_per_texel: float = 8.0
    max_regions: int = 32
    max_rays: int = 40000

    def __post_init__(self) -> None:
        def positive(name: str, v: float, allow_zero: bool = False) -> None:
            if not (math.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
                raise VolumeError(f"light settings: {name} must be finite and {'>=' if allow_zero else '>'} 0, "
                                  f"got {v!r}")

        positive("threshold_factor", float(self.threshold_factor))
        if not 0 <= float(self.threshold_percentile) <= 100:
            raise VolumeError(f"light settings: threshold_percentile must be in [0, 100], "
                              f"got {self.threshold_percentile!r}")
        if self.threshold is not None:
            positive("threshold", float(self.threshold))
        for name in ("region_relative", "bright_relative"):
            v = float(getattr(self, name))
            if not 0 < v < 1:
                raise VolumeError(f"light settings: {name} must be in (0, 1), got {v!r}")
        positive("max_cv", float(self.max_cv))
        positive("max_residual", float(self.max_residual))
        if not 0 <= float(self.min_energy_share) < 1:
            raise VolumeError(f"light settings: min_energy_share must be in [0, 1), got {self.min_energy_share!r}")
        if int(self.min_count) < 1 or int(self.max_regions) < 1 or int(self.texture_max_res) < 1:
            raise VolumeError("light settings: min_count, max_regions and texture_max_res must be >= 1")
        seeds = tuple(tuple(float(c) for c in s) for s in self.seeds)
        if any(len(s) != 3 or not all(math.isfinite(c) for c in s) for s in seeds):
            raise VolumeError(f"light settings: seeds must be finite (x, y, z) triples, got {self.seeds!r}")
        object.__setattr__(self, "seeds", seeds)
        shapes = tuple(self.shapes)
        if not shapes or any(s not in SHAPES for s in shapes):
            raise VolumeError(f"light settings: shapes must be a non-empty subset of {SHAPES}, got {shapes!r}")
        object.__setattr__(self, "shapes", shapes)

    def as_dict(self) -> dict[str, Any]:
        return {k: (list(map(list, v)) if k == "seeds" else list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class SkippedRegion:
    """A seed or region that did not become a light, and why."""

    seed: tuple[float, float, float]
    reason: str
    energy_share: float | None = None
    region_voxels: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {"seed": list(self.seed), "reason": self.reason, "energy_share": self.energy_share,
                "region_voxels": self.region_voxels}


@dataclass(frozen=True)
class LightExtraction:
    """What :func:`usdibl.spatial.lights.extract_lights` found: lights (by energy, descending), what it skipped, and
    the threshold it used."""

    lights: tuple[AreaLight, ...]
    skipped: tuple[SkippedRegion, ...]
    threshold: float
    stats: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"threshold": self.threshold, "lights": [x.as_dict() for x in self.lights],
                "skipped": [s.as_dict() for s in self.skipped], "stats": dict(self.stats)}

