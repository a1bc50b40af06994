"""The re-lit fill (reprojection.fill.relight_fill) through the reflectance's shared gather, with a
light: texels no probe saw are re-lit as albedo x E / pi, E from the lamp (sampled on its
emitting side with shadow rays) and the other surfaces' radiance.

The room is test_reflectance's closed 2 x 2 x 2 m box under one 0.5 m ceiling panel of 200 nits
emitting down; walls and ceiling at 1 nit; the floor of albedo 0.4 at 0.4 / pi x E, with
E = pi (1 - F) + 200 pi F exactly (F the floor point's view factor to the panel). The floor is
observed only at x < -0.6 m, away from the panel; the ceiling above the panel is not
either (nobody sees behind a flush panel).
"""
from __future__ import annotations

import numpy as np

from test_reflectance import LIGHT_HALF, box_meshes, ceiling_light, rect_view_factor
from usdibl.spatial.reproject import build_atlas
from usdibl.spatial.reprojection.caster import Caster
from usdibl.spatial.reprojection.fill import RELIGHT_MIN_GAP, relight_fill

_L0, _LAMP, _RHO, _TEXEL = 1.0, 200.0, 0.4, 0.05
#: the floor is observed at x < _SEEN_X only (where the panel gives little of E)
_SEEN_X = -0.6


def _room():
    atlases = [build_atlas(m, _TEXEL) for m in box_meshes()]
    light = ceiling_light(_LAMP)
    radiance, observed, truth = [], [], []
    for a in atlases:
        w = a.texel_world.astype(np.float64)
        rad = np.where(a.chart, _L0, 0.0)
        seen = a.chart.copy()
        if a.name == "floor":
            f = rect_view_factor(w[..., 0], w[..., 2], 1.998)
            rad = np.where(a.chart, _RHO * ((1.0 - f) * _L0 + f * _LAMP), 0.0)
            seen = a.chart & (w[..., 0] < _SEEN_X)
        elif a.name == "ceiling":
            seen = a.chart & (np.maximum(np.abs(w[..., 0]), np.abs(w[..., 2])) > LIGHT_HALF + 0.3)
        truth.append(rad)
        radiance.append(np.where(seen[..., None], rad[..., None], 0.0).repeat(3, -1).astype(np.float32))
        observed.append(seen)
    return atlases, light, radiance, observed, truth


def test_the_unseen_floor_is_relit_by_the_panel_and_the_ceiling_behind_it_stays_dark():
    atlases, light, radiance, observed, truth = _room()
    out, relit = relight_fill(atlases, radiance, observed, Caster(atlases, [light]), [light], np.zeros(3))
    names = [a.name for a in atlases]
    fl, ce = names.index("floor"), names.index("ceiling")
    a = atlases[fl]
    gap = RELIGHT_MIN_GAP * _TEXEL
    far = a.chart & (a.texel_world[..., 0] > _SEEN_X + gap + _TEXEL)
    assert far.sum() > 200 and relit[fl] > 50
    got, want = out[fl][far, 1].astype(np.float64), truth[fl][far]
    # the panel lights the floor's middle (E 4.8 pi) 1.4 times its far edge (E 3.4 pi) and gives
    # the observed strip little: a fill without the lamp is 26 % low in the middle (the albedo
    # from the strip absorbs the rest), one that counted it twice (its shadow rays and the
    # hemisphere rays that meet it) far too high
    centre = far & (np.abs(a.texel_world[..., 0]) < 0.25) & (np.abs(a.texel_world[..., 2]) < 0.25)
    assert abs(out[fl][centre, 1].mean() - truth[fl][centre].mean()) / truth[fl][centre].mean() < 0.05
    assert truth[fl][centre].mean() > 1.3 * truth[fl][far & (np.abs(a.texel_world[..., 2]) > 0.8)].mean()
    # the ceiling behind the flush panel: the panel's back is dark and hides the room
    c = atlases[ce]
    behind = c.chart & (np.maximum(np.abs(c.texel_world[..., 0]), np.abs(c.texel_world[..., 2])) < LIGHT_HALF - gap)
    assert behind.any() and relit[ce] > 0
    assert float(out[ce][behind].max()) < 0.1 * _L0
    # the observed texels keep their values to the bit
    for r, o, s in zip(radiance, out, observed):
        assert np.array_equal(o[s], r[s])
