"""The steps of light extraction, one module a step (:func:`usdibl.spatial.lights.extract_lights`
runs them; its module docstring describes the pipeline).

=================  ===========================================================================
module             step
=================  ===========================================================================
``threshold``      1. luminance of the voxel means, the threshold tau
``crop``           the dense window of the sparse volume the steps work in
``seeds``          2. photo-consistent local maxima, or the user's seeds
``ray_seeds``      2b. small lamps: bright local maxima where most positions' bright rays meet
``regions``        3. region growing (and the PCA of each region, step 4, ``pca``)
``plane``          5. the emitter plane: ray agreement / Tenengrad, offset scan + Nelder-Mead
``fit_rays``       5.-7. with radiance samples: plane, shape, texture and energy from the rays
``fit_volume``     5.-7. without samples: from the volume alone
``shape``          6. rect, disk and sphere fits and their residuals
``texture``        7. the radiance texture, from rays or volume
``flux``           7. an unresolved light's radiance from its pixels' flux
``make``           a fit as an :class:`~usdibl.spatial.light.AreaLight`
``fit``            one region: degenerate cases, rays or volume
``energy``         8. energy share, duplicates, what is kept
``rays``           the radiance samples prepared once
``settings``       :class:`LightSettings`, :class:`LightExtraction`, :class:`SkippedRegion`
``vectors``        unit vectors, plane frames, a light's axes and outline
=================  ===========================================================================

Nothing here knows how a light is written (encodings are :mod:`usdibl.usd.lights_layer`'s).
"""
