"""Spatially varying lighting: the focal volume of radiance samples (Unger et al. 2013).

Where each step lives: radiance samples (:mod:`.radiance_samples`); the focal volume
(:mod:`.focal_volume`, code in :mod:`.focal`; its .vdb files in :mod:`usdibl.io.vdb`); lights
(:mod:`.lights`); the scene model (:mod:`.geometry`, code in :mod:`.geom`); reprojection onto
it (:mod:`.reproject`); the far field (:mod:`.farfield`); the stage runners
(:mod:`.focal_stage`, :mod:`.spatial_stage`).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

from .focal_volume import (
    FOCAL_VDB_GRIDS,
    LUMINANCE_WEIGHTS,
    FocalVolume,
    GridSpec,
    bounds_from_rays,
    build_focal_volume,
    estimate_focal_memory,
    focal_surface_plane,
    read_focal_volume_vdb,
    reference_counts,
    reference_visits,
    sample_volume,
    voxel_size_from_footprint,
    write_focal_volume_vdb,
)

from .lights import LightExtraction, LightSettings, extract_lights
from .radiance_samples import RadianceSamples, radiance_samples

__all__ = [
    "LightExtraction",
    "LightSettings",
    "extract_lights",
    "RadianceSamples",
    "radiance_samples",
    "FOCAL_VDB_GRIDS",
    "LUMINANCE_WEIGHTS",
    "FocalVolume",
    "GridSpec",
    "bounds_from_rays",
    "build_focal_volume",
    "estimate_focal_memory",
    "focal_surface_plane",
    "read_focal_volume_vdb",
    "reference_counts",
    "reference_visits",
    "sample_volume",
    "voxel_size_from_footprint",
    "write_focal_volume_vdb",
]
