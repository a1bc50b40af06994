"""The cross-frame check of the reprojection (reprojection.gather.CROSS_FRAME_REJECT): a probe
that sees the floor through a box the model lacks paints the box's radiance on it; the other
probes, which see the floor itself, outvote it over a block of texels."""
from __future__ import annotations

import numpy as np

from usdibl.spatial.geometry import SurfaceMesh, rectangle_mesh
from usdibl.spatial.reproject import build_atlas, reproject
from usdibl.spatial.reprojection import gather

_LUM = np.array([0.2126, 0.7152, 0.0722])
_BOX = (np.array([0.2, 0.0, 0.2]), np.array([0.5, 0.4, 0.5]))  # in the truth only
_BOX_RADIANCE = 5.0


def _pattern(p):
    return (1.0 + 0.5 * np.sin(2 * np.pi * p[:, 0] / 0.8) * np.cos(2 * np.pi * p[:, 2] / 0.6))[:, None] * [1.0, 0.8, 0.6]


def _crosses_box(a, b, lo, hi):
    v = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - a) / v, (hi - a) / v
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= 1.0)


def _painted_scene():
    rng = np.random.default_rng(5)
    pts, tri = rectangle_mesh([-1.0, 0, 1.0], [2.0, 0, 0], [0, 0, -2.0])
    atlas = build_atlas(SurfaceMesh("floor", pts, tri, "room"), 0.025)
    origins = np.array([[x, 1.2, z] for x in (-0.6, 0.0, 0.6) for z in (-0.6, 0.0, 0.6)])
    n = 14000  # about two samples a texel: a texel's own robust mean cannot outvote one
    x = np.c_[rng.uniform(-0.95, 0.95, n), np.zeros(n), rng.uniform(-0.95, 0.95, n)]
    frame = np.arange(n) % len(origins)
    o = origins[frame]
    d = (x - o) / np.linalg.norm(x - o, axis=1, keepdims=True)
    rad = _pattern(x)
    painted = _crosses_box(o, x, *_BOX)
    rad[painted] = _BOX_RADIANCE
    return atlas, o, d, rad.astype(np.float32), frame, x, painted


def _errors(monkeypatch, on):
    """Relative error of every chart texel; those hidden by the box from 1 - 2 of the 9 probes (a
    minority the others outvote); those under it or hidden from more."""
    atlas, o, d, rad, frame, x, painted = _painted_scene()
    monkeypatch.setattr(gather, "CROSS_FRAME_REJECT", on)
    tex = reproject([atlas], [], o, d, rad, frames=frame).textures[0]
    w = atlas.texel_world[atlas.chart].astype(np.float64)
    truth = _pattern(w) @ _LUM
    err = np.abs(tex.radiance[atlas.chart] @ _LUM - truth) / truth
    lo, hi = _BOX
    under = np.all((w[:, [0, 2]] >= lo[[0, 2]] - 0.05) & (w[:, [0, 2]] <= hi[[0, 2]] + 0.05), axis=1)
    hidden = np.zeros(len(w))
    for oi in np.unique(o, axis=0):  # probes that the truth's box hides the texel from
        hidden += _crosses_box(np.repeat(oi[None], len(w), 0), w, *_BOX)
    return err, (hidden >= 1) & (hidden <= 2) & ~under, under | (hidden > 2)


def test_a_box_the_model_lacks_is_outvoted_by_the_probes_that_see_the_floor(monkeypatch):
    err_off, near, under = _errors(monkeypatch, False)
    err_on, _, _ = _errors(monkeypatch, True)
    assert near.sum() > 200
    # without the check the shadowed texels beside the box carry the box (5 nits on a 0.5 - 1.5 floor)
    assert np.mean(err_off[near]) > 0.5
    assert np.mean(err_on[near]) < 0.25 * np.mean(err_off[near])
    # elsewhere the texture is as before: the check rejects no frame that agrees
    rest = ~near & ~under  # (under the box, or hidden from 3 or more probes: not outvoted)
    assert np.median(err_on[rest]) < 0.03 and np.median(err_off[rest]) < 0.03
