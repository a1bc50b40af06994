"""Step 4, hole filling and seams: pull-push from the observed texels, which also dilates the charts.

References
----------
Gortler, S. J., Grzeszczuk, R., Szeliski, R., Cohen, M. F. (1996). The lumigraph. SIGGRAPH.
"""
from __future__ import annotations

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
#: room of a few bright patches to about 10 %, which the albedo's ratio shares).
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
#: Offset of a re-lit ray's origin along the normal, metres (1 mm: clear of the surface).
RELIGHT_EPS = 1e-3
#: Passes (2: the second re-lights with the first's fill, a box side that faces a filled wall).
RELIGHT_PASSES = 2


def _cosine_dirs(normals: NDArray, k: int, rng: np.random.Generator) -> NDArray:
    """(M, k, 3) cosine-distributed unit directions about unit ``normals`` (M, 3), stratified."""
    m = len(normals)
    s = int(np.ceil(np.sqrt(k)))
    cells = np.stack(np.meshgrid(np.arange(s), np.arange(s), indexing="ij"), -1).reshape(-1, 2)[:k]
    u = (cells[None, :, 0] + rng.random((m, k))) / s
    v = (cells[None, :, 1] + rng.random((m, k))) / s
    r, phi = np.sqrt(u), 2.0 * np.pi * v
    loc = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - u, 0.0))], -1)
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t = np.cross(n, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    return loc[..., :1] * t[:, None] + loc[..., 1:2] * b[:, None] + loc[..., 2:] * n[:, None]


def _lookup(atlases: Sequence[Any], flat: NDArray, offsets: NDArray, lights: Sequence[Any], escape: NDArray,
            hits: Any, lamp_hits: Any, d: NDArray) -> NDArray:
    """(N, 3) radiance along rays ``d``: a light hit on its emitting side before the meshes (a sphere
    from anywhere; a rect's or disk's back is dark and hides nothing, as in a renderer), else
    the mesh's current texel, else ``escape``."""
    from .caster import HIT_LIGHT, HIT_MESH
    out = np.repeat(np.asarray(escape, np.float64)[None], len(hits.kind), 0)
    for i, a in enumerate(atlases):
        j = np.flatnonzero((hits.kind == HIT_MESH) & (hits.target == i))
        if not len(j):
            continue
        f = a.faces[hits.tri[j]]
        u, v = hits.bary[j, 0:1].astype(np.float64), hits.bary[j, 1:2].astype(np.float64)
        uv = (1.0 - u - v) * a.uv[f[:, 0]] + u * a.uv[f[:, 1]] + v * a.uv[f[:, 2]]
        ix = np.clip(np.floor(uv[:, 0] * a.width).astype(np.int64), 0, a.width - 1)
        iy = np.clip(np.floor(uv[:, 1] * a.height).astype(np.int64), 0, a.height - 1)
        out[j] = flat[offsets[i] + iy * a.width + ix]
    if lamp_hits is None:
        return out
    for i, light in enumerate(lights):
        sel = (lamp_hits.kind == HIT_LIGHT) & (lamp_hits.target == i) & (lamp_hits.distance < hits.distance)
        if light.radiance is None or not sel.any():
            continue
        if light.shape != "sphere":
            sel &= d @ np.asarray(light.normal, np.float64) < 0.0
        out[sel] = np.asarray(light.radiance, np.float64)
    return out


def _irradiance(caster: Any, x: NDArray, n: NDArray, look: Any, rng: np.random.Generator,
                lamps: Any = None) -> NDArray:
    """(M, 3) irradiance at points ``x`` on the side of their normals ``n`` (a mesh's winding: the
    side it is seen from, :class:`usdibl.spatial.geometry.SurfaceMesh`); ``caster`` holds the
    meshes, ``lamps`` (a Caster, optional) the lights."""
    if not len(x):
        return np.zeros((0, 3))
    d = _cosine_dirs(n, RELIGHT_RAYS, rng).reshape(-1, 3)
    o = np.repeat(x + RELIGHT_EPS * n, RELIGHT_RAYS, 0)
    h = caster.cast(o, d)
    return np.pi * look(h, None if lamps is None else lamps.cast(o, d), d).reshape(len(x), RELIGHT_RAYS, 3).mean(1)


def relight_fill(atlases: Sequence[Any], radiance: Sequence[NDArray], observed: Sequence[NDArray], caster: Any,
                 lights: Sequence[Any], escape: ArrayLike, *, lamps: Any = None, seed: int = 0) -> tuple[list[NDArray], list[int]]:
    """Texels far from every observation re-lit from the model: L = albedo * E / pi.

    For each mesh, E is the irradiance the model (its current textures, its lights, ``escape``
    for rays that leave it) gives a texel on the side its winding faces, from
    :data:`RELIGHT_RAYS` cosine-distributed rays; the albedo is the median of pi L / E over up to
    :data:`RELIGHT_ALBEDO_POINTS` of the mesh's observed texels (per channel). Texels at least
    :data:`RELIGHT_MIN_GAP` texels from an observed one are re-lit on a grid of
    :data:`RELIGHT_STRIDE`; pull-push fills between them and the observed texels.

    Parameters
    ----------
    atlases : sequence of MeshAtlas
    radiance : sequence of (H, W, 3)
        Each mesh's filled texture (the first pass's lookups).
    observed : sequence of (H, W) bool
    caster : Caster
        Of exactly these atlases (no lights).
    lamps : Caster, optional
        Of exactly ``lights`` (no meshes).
    escape : (3,) array_like
        Radiance of a ray that leaves the model.

    Returns
    -------
    (textures, relit): the new float32 textures and the number of re-lit points of each mesh.
    """
    from scipy import ndimage
    rng = np.random.default_rng(seed)
    esc = np.asarray(escape, dtype=np.float64).reshape(3)
    offsets = np.cumsum([0] + [a.width * a.height for a in atlases])
    out = [np.asarray(r, np.float32) for r in radiance]
    relit = [0] * len(atlases)
    for _ in range(RELIGHT_PASSES):
        flat = np.concatenate([r.reshape(-1, 3) for r in out]).astype(np.float64)

        def look(h: Any, lh: Any, d: NDArray) -> NDArray:
            return _lookup(atlases, flat, offsets, lights, esc, h, lh, d)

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
            e_obs = _irradiance(caster, a.texel_world[oy, ox].astype(np.float64),
                                a.texel_normal[oy, ox].astype(np.float64), look, rng, lamps)
            l_obs = np.asarray(radiance[i], np.float64)[oy, ox]
            ok = e_obs > 1e-9
            albedo = np.array([np.median(np.pi * l_obs[ok[:, c], c] / e_obs[ok[:, c], c]) if ok[:, c].any() else 0.0
                               for c in range(3)])
            ty, tx = np.nonzero(tgt)
            e = _irradiance(caster, a.texel_world[ty, tx].astype(np.float64),
                            a.texel_normal[ty, tx].astype(np.float64), look, rng, lamps)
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
OPPOSITE_FACE_FILL = False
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
