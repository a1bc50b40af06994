"""Reprojection of radiance samples onto the scene model as HDR textures.

Each step below is a module of :mod:`usdibl.spatial.reprojection` (``atlas``, ``caster``,
``gather`` with ``robust``, ``fill``, ``openings``, ``emitters``, ``seating``,
``texture_files``), with its tuning numbers named there; this module keeps every public name
importable. Luminance decisions take the working space's weights (``luminance``:
:func:`usdibl.capture.colour.luminance_weights`), not written-out Rec.709 numbers.

Unger et al. (2013, section 5): once the geometry is known, every radiance sample is
reprojected onto it and stored as a texture. Here:

1. **UV atlas** (:func:`build_atlas`): xatlas charts and packs each mesh at a texel density
   derived from the samples' footprint on the surfaces (:func:`texel_size_from_footprint`) or
   given, with padding between charts.
2. **Casting** (:class:`Caster`): every sample's ray is intersected with Embree (embreex)
   against all meshes *and* the area lights; the nearest hit gets the sample. Samples that hit
   nothing leave the model (through openings) and go to the far field
   (:mod:`usdibl.spatial.farfield`).
3. **Per-texel robust means** (:func:`reproject`): each texel keeps the samples whose hit falls
   in it, down-weighted at grazing incidence by |n . d|; samples further than ``reject_k``
   robust standard deviations (1.4826 MAD of log luminance) from the texel's median are
   rejected as outliers (occluder edges, specular glints, geometry errors); the texel stores
   the weighted mean, the sample count, the weight and the robust spread of log luminance
   (the per-texel photo-consistency, which finds openings: :func:`find_openings`).
4. **Hole filling and seams** (:func:`pull_push`): texels no sample reached are filled by
   pull-push (Gortler et al. 1996) from the observed ones, which also fills the atlas around
   every chart (dilation), so bilinear lookups and mip levels at chart borders never see
   black.

Area lights that no extracted lights layer provides are found as emitters on the textures
(:func:`lights_from_textures`): connected texels far brighter than the scene become a
UsdLux-style rectangle light in front of the surface, with the energy of those texels, and
the texels are refilled from their surroundings so nothing is counted twice.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.

Gortler, S. J., Grzeszczuk, R., Szeliski, R., Cohen, M. F. (1996). The lumigraph. SIGGRAPH.

Young, J. (2018-). xatlas: mesh parameterization / UV unwrapping library.

Wald, I. et al. (2014). Embree: a kernel framework for efficient CPU ray tracing. ACM TOG 33(4).
"""
from __future__ import annotations

from .reprojection.atlas import MeshAtlas, build_atlas, texel_size_from_footprint
from .reprojection.caster import HIT_LIGHT, HIT_MESH, HIT_NONE, Caster, Hits
from .reprojection.emitters import lights_from_textures
from .reprojection.fill import pull_push
from .reprojection.gather import Reprojection, SurfaceTexture, reproject
from .reprojection.openings import find_openings
from .reprojection.robust import bin_medians, robust_means
from .reprojection.seating import clear_lines_of_sight, seat_lights
from .reprojection.texture_files import write_surface_texture

__all__ = [
    "MeshAtlas",
    "Hits",
    "Caster",
    "SurfaceTexture",
    "Reprojection",
    "texel_size_from_footprint",
    "build_atlas",
    "robust_means",
    "bin_medians",
    "reproject",
    "pull_push",
    "find_openings",
    "lights_from_textures",
    "seat_lights",
    "clear_lines_of_sight",
    "write_surface_texture",
    "HIT_NONE",
    "HIT_MESH",
    "HIT_LIGHT",
]
