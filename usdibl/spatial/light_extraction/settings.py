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

#: The percentile rule's defaults (the sample room's: a light is two orders of magnitude above
#: what 90 % of its volume holds); other values select ``threshold_method="percentile"``.
DEFAULT_FACTOR = 100.0
DEFAULT_PERCENTILE = 90.0


@dataclass(frozen=True)
class LightSettings:
    """Parameters of :func:`usdibl.spatial.lights.extract_lights`.

    Attributes
    ----------
    threshold_method : {"auto", "percentile"}
        How the seed / region threshold tau is chosen: "auto" (default) from the scene's data
        (:func:`usdibl.spatial.light_extraction.threshold.auto_threshold`); "percentile":
        ``tau = threshold_factor * percentile(voxel luminance, threshold_percentile)``. Giving
        a factor or percentile other than the defaults selects "percentile".
    threshold_factor, threshold_percentile : float
        The percentile rule (100 x the 90th percentile: the sample room's numbers).
    threshold : float, optional
        Absolute luminance threshold in nits; overrides the method.
    region_relative : float
        Region growing keeps voxels >= ``max(tau, region_relative * Y_seed)``.
    bright_relative : float
        A ray (or cross-section point) is "bright" at >= ``bright_relative * Y_seed``: 0.5 puts
        the edge where a pixel is half covered, i.e. at its centre.
    max_cv : float
        Largest coefficient of variation of a seed voxel's rays (photo-consistency).
    min_count : int
        Fewest rays crossing a seed voxel (3: the fewest whose variance says anything; a lamp 6 m
        from the probes is crossed by 1 - 10 rays per voxel at a 512-wide panorama's footprint at
        2 m; the ray fits, their convergence and the energy share judge the rest).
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
    room_bounds : ((3,), (3,)), optional
        The reconstructed room's box (metres): a light whose centre lies outside it (by more
        than :data:`usdibl.spatial.light_extraction.room.ROOM_TOLERANCE_M`) is dropped and
        counted.
    """

    threshold_method: str = "auto"
    threshold_factor: float = 100.0
    threshold_percentile: float = 90.0
    threshold: float | None = None
    region_relative: float = 0.5
    bright_relative: float = 0.5
    max_cv: float = 0.25
    min_count: int = 3
    min_energy_share: float = 0.01
    max_residual: float = 0.5
    seeds: tuple[tuple[float, float, float], ...] = ()
    seed_snap_voxels: int = 3
    shapes: tuple[str, ...] = SHAPES
    texture_max_res: int = 64
    texture_samples_per_texel: float = 8.0
    max_regions: int = 32
    max_rays: int = 40000
    room_bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    def __post_init__(self) -> None:
        def positive(name: str, v: float, allow_zero: bool = False) -> None:
            if not (math.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
                raise VolumeError(f"light settings: {name} must be finite and {'>=' if allow_zero else '>'} 0, "
                                  f"got {v!r}")

        positive("threshold_factor", float(self.threshold_factor))
        if self.threshold_method not in ("auto", "percentile"):
            raise VolumeError(f"light settings: threshold_method must be 'auto' or 'percentile', got "
                              f"{self.threshold_method!r}")
        if self.threshold_method == "auto" and (float(self.threshold_factor) != DEFAULT_FACTOR
                                                or float(self.threshold_percentile) != DEFAULT_PERCENTILE):
            object.__setattr__(self, "threshold_method", "percentile")
        if self.room_bounds is not None:
            lo, hi = (tuple(float(c) for c in b) for b in self.room_bounds)
            if len(lo) != 3 or len(hi) != 3 or not all(math.isfinite(c) for c in lo + hi) or any(
                    b <= a for a, b in zip(lo, hi)):
                raise VolumeError(f"light settings: room_bounds must be two finite corners, min < max, got "
                                  f"{self.room_bounds!r}")
            object.__setattr__(self, "room_bounds", (lo, hi))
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
        return {k: (list(map(list, v)) if k in ("seeds", "room_bounds") and v is not None
                    else list(v) if isinstance(v, tuple) else v)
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
    the threshold it used (``stats["threshold_choice"]``: how it was chosen). ``far_field``: sorted int64
    indices of the radiance samples that are bright (>= the threshold) but converge on no light in the
    room (the sun, a bright sky through an opening): they belong to the far field (None without samples)."""

    lights: tuple[AreaLight, ...]
    skipped: tuple[SkippedRegion, ...]
    threshold: float
    stats: Mapping[str, Any] = field(default_factory=dict)
    far_field: Any = None

    @property
    def threshold_choice(self) -> dict[str, Any]:
        """How the threshold was chosen: ``{"method", "value", "statistics"}`` (for provenance)."""
        return dict(self.stats.get("threshold_choice", {"method": "given", "value": self.threshold,
                                                         "statistics": {}}))

    def as_dict(self) -> dict[str, Any]:
        return {"threshold": self.threshold, "lights": [x.as_dict() for x in self.lights],
                "skipped": [s.as_dict() for s in self.skipped], "stats": dict(self.stats),
                "far_field_rays": 0 if self.far_field is None else int(len(self.far_field))}

