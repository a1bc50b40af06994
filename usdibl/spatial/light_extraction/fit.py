"""Steps 5 to 7 for one region: plane, shape, extent and texture, from the rays or the volume.

:func:`fit_candidate` decides how a region is fitted (with the radiance samples,
:mod:`.fit_rays`; without them, :mod:`.fit_volume`) and handles the degenerate regions listed
in :mod:`usdibl.spatial.lights`; :func:`usdibl.spatial.light_extraction.make.make_light` turns a fit into
an :class:`~usdibl.spatial.light.AreaLight`.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..light import AreaLight
from .crop import Crop
from .fit_rays import fit_with_rays
from .fit_volume import planar_from_volume, sphere_from_volume
from .pca import UNIFORM_VARIANCE_DIVISOR
from .rays import SampleSet
from .regions import Candidate
from .settings import LightSettings

__all__ = ["fit_candidate", "POINT_LIKE_VOXELS", "SPHERE_ISOTROPY"]

#: A region whose full extents (sqrt(12 lambda)) are all at most 1.5 voxels is point-like (one
#: voxel across, give or take the PCA's smearing); one whose second extent is, line-like.
POINT_LIKE_VOXELS = 1.5

#: Without samples a region is a sphere iff its smallest / largest eigenvalue is at least 1/4
#: (isotropic: half as thick as it is long, or rounder).
SPHERE_ISOTROPY = 0.25


def fit_candidate(crop: Crop, cand: Candidate, smp: SampleSet | None, settings: LightSettings
                  ) -> tuple[AreaLight, NDArray | None] | str:
    """Fit one region: a light (and the sample indices it explains), or the reason it was skipped."""
    h = crop.h
    ext = np.sqrt(UNIFORM_VARIANCE_DIVISOR * cand.eigenvalues)
    point_like = bool(np.all(ext <= POINT_LIKE_VOXELS * h + 1e-9))
    line_like = (not point_like) and bool(ext[1] <= POINT_LIKE_VOXELS * h + 1e-9)
    flags: list[str] = []
    if smp is not None:
        return fit_with_rays(crop, cand, smp, settings, flags, point_like)
    flags.append("volume-only")
    if point_like:
        if "sphere" not in settings.shapes:
            return "point-like region (one voxel across) and shape 'sphere' is not allowed"
        return sphere_from_volume(crop, cand, settings, flags + ["point-like"]), None
    if line_like:
        return (f"line-like region ({ext[0]:.3f} x {ext[1]:.3f} x {ext[2]:.3f} m): the emitting plane's "
                "rotation about the line is undetermined without radiance samples")
    if cand.eigenvalues[2] / cand.eigenvalues[0] >= SPHERE_ISOTROPY and "sphere" in settings.shapes:
        return sphere_from_volume(crop, cand, settings, flags), None
    if not {"rect", "disk"} & set(settings.shapes):
        return "anisotropic region and no planar shape allowed"
    out = planar_from_volume(crop, cand, settings, flags)
    return out if isinstance(out, str) else (out, None)
