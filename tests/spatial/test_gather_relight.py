"""The re-lit fill of the reprojection (reprojection.fill.RELIGHT_FILL): a box side that faces a
wall a few decimetres away is seen by no probe; pull-push fills it from the box's other charts,
re-lighting gives it albedo x the irradiance the model's wall gives it / pi.

The room (known radiance): two parallel 2 x 2 m walls, W at x = 1 (2 nits) and W2 at x = -0.5
(1 nit), everything else black; a grey box (albedo 0.5) x 0.5 - 0.7, y 0 - 0.6, z -0.3 - 0.3
between them, lit by the walls alone: its radiance is 0.5 x (2 F_W + 1 F_W2) (F the view
factors, by quadrature here). The probes stand at x <= 0.6: none sees the box's +x side.
"""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.spatial.geometry import SurfaceMesh, rectangle_mesh
from usdibl.spatial.reproject import build_atlas, reproject
from usdibl.spatial.reprojection import fill
from usdibl.spatial.reprojection.caster import HIT_MESH, Caster
from usdibl.spatial.reprojection.fill import _cosine_dirs

_ALBEDO = 0.5
_LO, _HI = np.array([0.5, 0.0, -0.3]), np.array([0.7, 0.6, 0.3])
_TEXEL = 0.025


def _box_mesh():
    pts, tris = [], []
    for ax in range(3):
        for side in (0, 1):
            o = _LO.copy()
            u, v = np.zeros(3), np.zeros(3)
            a, b = (ax + 1) % 3, (ax + 2) % 3
            o[ax] = (_LO, _HI)[side][ax]
            u[a], v[b] = _HI[a] - _LO[a], _HI[b] - _LO[b]
            p, t = rectangle_mesh(o, u if side else v, v if side else u)
            tris.append(t + sum(len(q) for q in pts))
            pts.append(p)
    return SurfaceMesh("box", np.concatenate(pts), np.concatenate(tris).astype(np.int32), "box")


def _walls_radiance(o, d):
    """Radiance along rays from outside the box: W 2 nits, W2 1 nit, else black (no occluder
    between a box face and a wall: the box is convex)."""
    out = np.zeros(len(o))
    for x, lum in ((1.0, 2.0), (-0.5, 1.0)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (x - o[:, 0]) / d[:, 0]
        p = o + np.nan_to_num(t)[:, None] * d
        ok = (t > 0) & (np.abs(p[:, 2]) <= 1.0) & (p[:, 1] >= 0.0) & (p[:, 1] <= 2.0)
        out[ok] = lum
    return out


def _box_truth(x, n):
    """The box's radiance at points ``x`` with outward normals ``n``: albedo / pi x irradiance."""
    rng = np.random.default_rng(1)
    d = _cosine_dirs(n, 1024, rng)
    o = np.repeat(x + 1e-4 * n, 1024, 0)
    return _ALBEDO * _walls_radiance(o, d.reshape(-1, 3)).reshape(len(x), -1).mean(1)


def _painted_box(box):
    """A box painted as the family paints furniture: a 1.5-nit top, sides at 0.2 nits with 10 %
    stripes, whatever lights them."""
    w, n = box.texel_world.astype(np.float64), box.texel_normal.astype(np.float64)
    side = 0.2 * (1.0 + 0.1 * np.sin(2 * np.pi * w[..., 1] / 0.15))
    return np.where(box.chart, np.where(n[..., 1] > 0.5, 1.5, side), 0.0)


def _scene(painted=False):
    w_pts, w_tri = rectangle_mesh([1.0, 0.0, -1.0], [0, 0, 2.0], [0, 2.0, 0])
    w2_pts, w2_tri = rectangle_mesh([-0.5, 0.0, -1.0], [0, 2.0, 0], [0, 0, 2.0])
    atlases = [build_atlas(SurfaceMesh("wall", w_pts, w_tri, "room"), _TEXEL),
               build_atlas(SurfaceMesh("wall2", w2_pts, w2_tri, "room"), _TEXEL), build_atlas(_box_mesh(), _TEXEL)]
    box = atlases[2]
    truth = np.zeros(box.chart.shape)
    if painted:
        truth = _painted_box(box)
    else:
        truth[box.chart] = _box_truth(box.texel_world[box.chart].astype(np.float64),
                                      box.texel_normal[box.chart].astype(np.float64))
    probes = np.array([[x, y, z] for x in (-0.2, 0.3) for y in (0.9, 1.6) for z in (-0.6, 0.6)] +
                      [[0.6, 1.8, -0.9], [0.6, 1.8, 0.9]])
    k = 20000  # Fibonacci sphere: about 1.5 cm footprints at 0.6 m, a texel of 2.5 cm
    i = np.arange(k) + 0.5
    phi, cz = np.pi * (1 + 5 ** 0.5) * i, 1 - 2 * i / k
    s = np.sqrt(1 - cz ** 2)
    dirs = np.stack([s * np.cos(phi), cz, s * np.sin(phi)], 1)
    o = np.repeat(probes, k, 0)
    d = np.tile(dirs, (len(probes), 1))
    hits = Caster(atlases).cast(o, d)
    lum = np.zeros(len(o))
    mesh = hits.kind == HIT_MESH
    lum[mesh & (hits.target == 0)] = 2.0
    lum[mesh & (hits.target == 1)] = 1.0
    on_box = np.flatnonzero(mesh & (hits.target == 2))
    f = box.faces[hits.tri[on_box]]
    u, v = hits.bary[on_box, :1].astype(np.float64), hits.bary[on_box, 1:].astype(np.float64)
    uv = (1 - u - v) * box.uv[f[:, 0]] + u * box.uv[f[:, 1]] + v * box.uv[f[:, 2]]
    ix = np.clip((uv[:, 0] * box.width).astype(int), 0, box.width - 1)
    iy = np.clip((uv[:, 1] * box.height).astype(int), 0, box.height - 1)
    lum[on_box] = truth[iy, ix]
    rad = (lum[:, None] * np.ones(3)).astype(np.float32)
    return atlases, o, d, rad, np.repeat(np.arange(len(probes)), k), truth


@pytest.fixture(scope="module")
def scene():
    return _scene()


def _hidden_side(monkeypatch, scene, on):
    atlases, o, d, rad, frame, truth = scene
    monkeypatch.setattr(fill, "RELIGHT_FILL", on)
    tex = reproject(atlases, [], o, d, rad, frames=frame).textures[2]
    box = atlases[2]
    side = box.chart & (box.texel_normal[..., 0] > 0.5) & ~tex.observed
    return tex, side, truth


def test_a_box_side_no_probe_sees_is_lit_by_the_wall_it_faces(monkeypatch, scene):
    off, side, truth = _hidden_side(monkeypatch, scene, False)
    on, _, _ = _hidden_side(monkeypatch, scene, True)
    assert side.sum() > 300  # the whole +x side (0.6 x 0.6 m) is unobserved
    y_truth = float(truth[side].mean())
    y_off, y_on = float(off.radiance[side, 1].mean()), float(on.radiance[side, 1].mean())
    assert 0.6 < y_truth < 0.9  # the 2-nit wall 0.3 m away
    assert abs(y_off - y_truth) / y_truth > 0.3  # pull-push fills it from the dimmer observed sides
    assert abs(y_on - y_truth) / y_truth < 0.05
    assert np.median(np.abs(on.radiance[side, 1] - truth[side]) / truth[side]) < 0.1
    # the observed texels are untouched
    assert np.array_equal(on.radiance[on.observed], off.radiance[off.observed])
    assert on.stats["relit_points"] > 0


def test_a_box_side_no_probe_sees_takes_the_finish_of_its_opposite_side(monkeypatch):
    atlases, o, d, rad, frame, truth = _scene(painted=True)
    box = atlases[2]
    out = {}
    for on in (False, True):
        monkeypatch.setattr(fill, "OPPOSITE_FACE_FILL", on)
        out[on] = reproject(atlases, [], o, d, rad, frames=frame).textures[2]
    side = box.chart & (box.texel_normal[..., 0] > 0.5) & ~out[True].observed
    assert side.sum() > 300
    y_truth = float(truth[side].mean())
    err = {on: abs(float(out[on].radiance[side, 1].mean()) - y_truth) / y_truth for on in out}
    assert err[False] > 0.15  # pull-push brings the lit top into the hidden side (0.21 here)
    assert err[True] < 0.05
    assert np.array_equal(out[True].radiance[out[True].observed], out[False].radiance[out[False].observed])
    assert out[True].stats["opposite_face_texels"] >= side.sum() // 2
