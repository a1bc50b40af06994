"""Step 4, hole filling and seams: pull-push from the observed texels, which also dilates the charts.

References
----------
Gortler, S. J., Grzeszczuk, R., Szeliski, R., Cohen, M. F. (1996). The lumigraph. SIGGRAPH.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["pull_push", "relight_fill", "opposite_face_fill", "RELIGHT_FILL", "OPPOSITE_FACE_FILL"]


def pull_push(image: ArrayLike, weight: ArrayLike) -> NDArray[np.float32]:
    """Fill an image where ``weight`` is 0 from where it is positive (pull-push).

    Pull: a pyramid of 2x2 weighted means, each level's weight the sum of its children's,
    clipped to 1. Push: from the coarsest level down, every texel is blended with the
    upsampled coarser level by (1 - its clipped weight). Observed texels (weight >= 1) keep
    their value exactly; texels far from any observation get a smooth interpolation; the
    whole image is filled, so it also dilates every chart into the atlas padding.

    Parameters
    ----------
    image : (H, W, C) array_like
    weight : (H, W) array_like
        >= 0; texels with weight >= 1 are kept as they are.

    Returns
    -------
    (H, W, C) float32

    References
    ----------
    Gortler et al. (1996), the lumigraph, section 3.3 (pull-push).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, None)
    if not (w > 0).any():
        return np.zeros(img.shape, np.float32)
    levels_c = [img * np.minimum(w, 1.0)[..., None]]
    levels_w = [np.minimum(w, 1.0)]
    while max(levels_w[-1].shape) > 1:
        cw, cc = levels_w[-1], levels_c[-1]
        h, ww = cw.shape
        ph, pw = h + (h % 2), ww + (ww % 2)
        cw2 = np.zeros((ph, pw))
        cc2 = np.zeros((ph, pw, img.shape[2]))
        cw2[:h, :ww], cc2[:h, :ww] = cw, cc
        sw = cw2[0::2, 0::2] + cw2[1::2, 0::2] + cw2[0::2, 1::2] + cw2[1::2, 1::2]
        sc = cc2[0::2, 0::2] + cc2[1::2, 0::2] + cc2[0::2, 1::2] + cc2[1::2, 1::2]
        nw = np.minimum(sw, 1.0)
        # premultiplied colour at the clipped weight
        with np.errstate(invalid="ignore", divide="ignore"):
            nc = np.where(sw[..., None] > 0, sc / np.maximum(sw, 1e-300)[..., None] * nw[..., None], 0.0)
        levels_w.append(nw)
        levels_c.append(nc)
    # push
    colour = np.where(levels_w[-1][..., None] > 0, levels_c[-1] / np.maximum(levels_w[-1], 1e-300)[..., None], 0.0)
    for lev in range(len(levels_w) - 2, -1, -1):
        cw, cc = levels_w[lev], levels_c[lev]
        h, ww = cw.shape
        up = np.repeat(np.repeat(colour, 2, axis=0), 2, axis=1)[:h, :ww]
        with np.errstate(invalid="ignore", divide="ignore"):
            own = np.where(cw[..., None] > 0, cc / np.maximum(cw, 1e-300)[..., None], 0.0)
        colour = cw[..., None] * own + (1.0 - cw[..., None]) * up
    out = colour.astype(np.float32)
    keep = w >= 1.0
    out[keep] = img[keep].astype(np.float32)
    return out



#: Re-light the texels no probe saw instead of pull-pushing them from their atlas neighbours
#: (:func:`relight_fill`). A box side that faces a wall a few decimetres away is seen by no
#: probe of a 0.5 - 1.5 m grid; pull-push fills it from the nearest charts in the atlas (the
#: box's lamp-lit top), not from what lights it: family seed 0 (the sample room) at full size,
#: its cabinet's +x side filled at 0.84 nits where the truth is 0.19, 94 % of corner_3's 69 %
#: error (docs/spatial_family.md, eighth session, HG). Off: the family cannot judge it (its truth
#: is painted, not lit: the re-lit floor behind seed 0's cabinet read 0.04 nits for 0.27).
RELIGHT_FILL = False
#: Cosine-distributed rays per re-lit point (64: the irradiance of a diffuse surface in a
#: room of a few bright patches to about 10 %, which the albedo's ratio shares); a square, the
#: hemisphere gather's strata (:func:`usdibl.spatial.reflectance.gather_irradiance`) squared.
RELIGHT_RAYS = 64
#: Re-lit points on a grid of this many texels (3: about 4 cm at the full-size texel of
#: 1.4 cm; pull-push interpolates between them).
RELIGHT_STRIDE = 3
#: Only texels at least this far (texels) from any observed texel are re-lit: pull-push
#: interpolates well across small holes and seams.
RELIGHT_MIN_GAP = 4.0
#: Observed texels a mesh (at most) that estimate its albedo (pi L / E, the median).
RELIGHT_ALBEDO_POINTS = 800
#: A mesh with fewer observed texels than this keeps its pull-push fill (no albedo to go on).
RELIGHT_MIN_OBSERVED = 50
#: Passes (2: the second re-lights with the first's fill, a box side that faces a filled wall).
RELIGHT_PASSES = 2


def _cosine_dirs(normals: NDArray, k: int, rng: np.random.Generator) -> NDArray:
    """(M, k, 3) cosine-distributed unit directions about unit ``normals`` (M, 3), stratified on a
    square grid (``k`` a square): :func:`usdibl.spatial.reflectance.cosine_directions`."""
    from ..reflectance import cosine_directions
    s = math.isqrt(int(k))
    if s * s != k:
        raise ValueError(f"_cosine_dirs: {k} rays is not a square number of strata")
    return cosine_directions(normals, s, rng)


def _irradiance(caster: Any, atlases: Sequence[Any], textures: Sequence[NDArray], lights: Sequence[Any],
                escape: NDArray, x: NDArray, n: NDArray, rng: np.random.Generator) -> NDArray:
    """(M, 3) irradiance at points ``x`` on the side of their normals ``n`` (a mesh's winding: the
    side it is seen from, :class:`usdibl.spatial.geometry.SurfaceMesh`): the reflectance's gather
    (:func:`usdibl.spatial.reflectance.gather_irradiance`: the lights sampled on their emitting
    side with shadow rays, :data:`RELIGHT_RAYS` hemisphere rays reading the meshes' current
    texels), a ray that leaves the model bringing ``escape`` (a one-texel far field)."""
    from ..reflectance import gather_irradiance
    if not len(x):
        return np.zeros((0, 3))
    far = np.broadcast_to(np.asarray(escape, np.float32).reshape(1, 1, 3), (1, 2, 3))
    e, _, _ = gather_irradiance(caster, x, n, atlases, textures, lights, far_field=np.ascontiguousarray(far),
                                hemisphere=math.isqrt(RELIGHT_RAYS), rng=rng)
    return e


def relight_fill(atlases: Sequence[Any], radiance: Sequence[NDArray], observed: Sequence[NDArray], caster: Any,
                 lights: Sequence[Any], escape: ArrayLike, *, seed: int = 0) -> tuple[list[NDArray], list[int]]:
    """Texels far from every observation re-lit from the model: L = albedo * E / pi.

    For each mesh, E is the irradiance the model (its current textures, its lights, ``escape``
    for rays that leave it) gives a texel on the side its winding faces (:func:`_irradiance`,
    the reflectance's gather with :data:`RELIGHT_RAYS` hemisphere rays); the albedo is the
    median of pi L / E over up to :data:`RELIGHT_ALBEDO_POINTS` of the mesh's observed texels
    (per channel). Texels at least :data:`RELIGHT_MIN_GAP` texels from an observed one are
    re-lit on a grid of :data:`RELIGHT_STRIDE`; pull-push fills between them and the observed
    texels.

    Parameters
    ----------
    atlases : sequence of MeshAtlas
    radiance : sequence of (H, W, 3)
        Each mesh's filled texture (the first pass's lookups).
    observed : sequence of (H, W) bool
    caster : Caster
        Of exactly these atlases and then ``lights``, in that order (as
        :func:`usdibl.spatial.reflectance.gather_irradiance` wants it).
    lights : sequence of AreaLight
        Each with a radiance (a light without one is skipped).
    escape : (3,) array_like
        Radiance of a ray that leaves the model.

    Returns
    -------
    (textures, relit): the new float32 textures and the number of re-lit points of each mesh.
    """
    from scipy import ndimage
    rng = np.random.default_rng(seed)
    esc = np.asarray(escape, dtype=np.float64).reshape(3)
    out = [np.asarray(r, np.float32) for r in radiance]
    relit = [0] * len(atlases)
    for _ in range(RELIGHT_PASSES):
        current = list(out)

        def irradiance(a: Any, yy: NDArray, xx: NDArray) -> NDArray:
            return _irradiance(caster, atlases, current, lights, esc, a.texel_world[yy, xx].astype(np.float64),
                               a.texel_normal[yy, xx].astype(np.float64), rng)

        new = []
        for i, a in enumerate(atlases):
            obs = np.asarray(observed[i], bool) & a.chart
            far = ndimage.distance_transform_edt(~obs) >= RELIGHT_MIN_GAP if obs.any() else a.chart
            yy, xx = np.mgrid[0:a.height, 0:a.width]
            tgt = a.chart & ~obs & far & (yy % RELIGHT_STRIDE == 0) & (xx % RELIGHT_STRIDE == 0)
            if obs.sum() < RELIGHT_MIN_OBSERVED or not tgt.any():
                new.append(out[i])
                continue
            oy, ox = np.nonzero(obs)
            pick = rng.choice(len(oy), min(len(oy), RELIGHT_ALBEDO_POINTS), replace=False)
            oy, ox = oy[pick], ox[pick]
            e_obs = irradiance(a, oy, ox)
            l_obs = np.asarray(radiance[i], np.float64)[oy, ox]
            ok = e_obs > 1e-9
            albedo = np.array([np.median(np.pi * l_obs[ok[:, c], c] / e_obs[ok[:, c], c]) if ok[:, c].any() else 0.0
                               for c in range(3)])
            ty, tx = np.nonzero(tgt)
            e = irradiance(a, ty, tx)
            seen = np.asarray(observed[i], bool)  # (with the texels beside a chart its samples reached)
            img = np.where(seen[..., None], np.asarray(radiance[i], np.float64), 0.0)
            img[ty, tx] = albedo * e / np.pi
            filled = pull_push(img, (seen | tgt).astype(np.float64))
            filled[seen] = np.asarray(radiance[i], np.float32)[seen]
            new.append(filled)
            relit[i] = int(len(ty))
        out = new
    return out, relit


#: Fill a box face no probe saw from the box's opposite face instead of pull-push from its atlas
#: neighbours (:func:`opposite_face_fill`): a furniture box's sides share their finish, its top
#: does not (the family's boxes: a "side" and a "top" pattern), and pull-push fills a side that
#: faces a wall from whatever charts xatlas packed next to it, often the top. Family seed 0 at
#: full size: its cabinet's +x side filled at 0.84 nits for 0.19 (94 % of corner_3's 69 %
#: error); seed 13: box_01's +z side 0.78 for 0.25 (50 % of corner_2's 47 %). On: at full size
#: (56b2a83) seed 0 corner_3 69.4 -> 26.4 %, seed 13 corner_2 47.5 -> 25.3 %; seeds 1, 2, 3, 6, 9,
#: 14, 19 lose no target (worst moves: 13's over_box_0 8.2 -> 9.8 %, 9's over_shape_0 6.1 -> 6.9 %);
#: test_room_family unchanged. Off again: with furniture.GROW_UNSEEN (on in main since) the boxes
#: grow into the unseen gaps and their grown faces take the front's finish where the truth sees the
#: walls: seed 0 corner_3 31.2 % off, 36.3 % on (002eb12; docs/spatial_family.md, eighth session, HG).
#: Measured again with GROW_UNSEEN on (ninth session, H4; f182fd2, full size, against the table of
#: docs/bench/spatial-family-full.session8.json): seed 13 corner_2 15.7 -> 10.8 % (still failing), seed 16
#: over_box_0 15.2 -> 15.6 % (its box's grown back does take the front's finish, 13806 texels: the
#: point's error is the +x room side, wall_xpos, not the fill); every other point of both rooms
#: within 0.5 points, no target changed. With seed 0's 31.2 -> 36.3 % a wash: still off.
#: On again (eleventh session): the growth no longer carries a box past its true sides
#: (furniture.GROW_SEEN_OWN_BOX, GROW_JUMP), so an unseen side faces the gap, not the wall: seed 0
#: corner_3 69 -> 26 %, seed 13 corner_2 32 -> 15 % (full size, the growth fixed; off, the sides
#: take the lamp-lit top's fill); docs/spatial_family.md, "A seen face's growth and its own box".
OPPOSITE_FACE_FILL = True
#: Texels a face group's normals may differ by and still be one face (|n . n'| >= this), and
#: the opposite face's (n . n' <= -this).
FACE_COS = 0.98


def opposite_face_fill(atlas: Any, radiance: ArrayLike, observed: ArrayLike) -> tuple[NDArray[np.float32], int]:
    """A box mesh's texels far from every observation (at least :data:`RELIGHT_MIN_GAP` texels)
    set to the per-channel median of the observed texels of the opposite face (normal within
    :data:`FACE_COS` of the reverse), where that face has at least :data:`RELIGHT_MIN_OBSERVED`
    of them; pull-push blends the rest. Meshes that are not boxes are returned as they are.

    Returns
    -------
    (texture, texels): the float32 texture and the number of texels set from an opposite face.
    """
    from scipy import ndimage
    rad = np.asarray(radiance, dtype=np.float32)
    seen = np.asarray(observed, bool)
    if getattr(atlas, "kind", "") != "box" or not seen.any():
        return rad, 0
    obs = seen & atlas.chart
    far = atlas.chart & ~obs & (ndimage.distance_transform_edt(~obs) >= RELIGHT_MIN_GAP)
    n = atlas.texel_normal.astype(np.float64)
    img = np.where(seen[..., None], rad.astype(np.float64), 0.0)
    tgt = np.zeros(far.shape, bool)
    todo = far.copy()
    while todo.any():
        y0, x0 = np.argwhere(todo)[0]
        ng = n[y0, x0]
        face = todo & (n @ ng >= FACE_COS)
        todo &= ~face
        if not face.any():
            todo[y0, x0] = False
            continue
        opp = obs & (n @ ng <= -FACE_COS)
        if opp.sum() < RELIGHT_MIN_OBSERVED:
            continue
        img[face] = np.median(rad[opp].astype(np.float64), axis=0)
        tgt |= face
    if not tgt.any():
        return rad, 0
    out = pull_push(img, (seen | tgt).astype(np.float64))
    out[seen] = rad[seen]
    return out, int(tgt.sum())
