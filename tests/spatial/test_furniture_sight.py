"""Fitted furniture against the lights (reprojection/seating.py): only the lines of sight the probe
images saw a lamp along condemn a mesh, and the pieces of one stereo cluster go together."""
from __future__ import annotations

import numpy as np

from usdibl.spatial.geom.furniture import PIECE_OF_STAT
from usdibl.spatial.geometry import SurfaceMesh, box_meshes
from usdibl.spatial.light import AreaLight
from usdibl.spatial.reprojection.seating import SIGHT_SEEN_SHARE, clear_lines_of_sight

WEIGHTS = np.array([0.2126, 0.7152, 0.0722])
LAMP_NITS = 1000.0
WALL_NITS = 1.0          # the family's lowest lamp-to-wall contrast is 20x: here 1000x
LIGHT_CENTRE = np.array([-1.5, 2.998, 0.0])
LIGHT_HALF = 0.3         # a 0.6 m square panel facing down
CABINET = (np.array([-0.6, 0.0, -0.6]), np.array([0.6, 1.2, 0.6]))
#: three low probes behind the cabinet (the true cabinet hides the lamp from them), nine above it
PROBES = np.array([[1.2, 0.5, z] for z in (-0.3, 0.0, 0.3)]
                  + [[x, 1.8, z] for x in (-1.0, 0.0, 1.0) for z in (-1.0, 0.0, 1.0)])


def _box(name: str, lo, hi, stats=None) -> SurfaceMesh:
    bm = box_meshes(np.asarray(lo, float), np.asarray(hi, float), np.eye(3), inward=False)
    pts, faces, off = [], [], 0
    for p, f, _ in bm.values():
        pts.append(p)
        faces.append(f + off)
        off += len(p)
    return SurfaceMesh(name, np.concatenate(pts), np.concatenate(faces).astype(np.int32), "box", dict(stats or {}))


def _lamp() -> AreaLight:
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [1, 0, 0], [0, 0, 1], [0, 1, 0], LIGHT_CENTRE
    return AreaLight(name="L", world_from_light=m, width=2 * LIGHT_HALF, height=2 * LIGHT_HALF,
                     radiance=np.full(3, LAMP_NITS))


def _fibonacci(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)


def _samples(cabinet_is_real: bool, n: int = 20000):
    """Each probe's samples (a Fibonacci sphere): the lamp's radiance where the ray reaches the
    panel (first hit; the cabinet in the way when it is real), the walls' elsewhere."""
    d = _fibonacci(n)
    dirs, lum, frame = [], [], []
    lo, hi = CABINET
    for i, o in enumerate(PROBES):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (LIGHT_CENTRE[1] - o[1]) / d[:, 1]
            hit = o + t[:, None] * d
            on = (t > 0) & (np.abs(hit[:, 0] - LIGHT_CENTRE[0]) <= LIGHT_HALF) & (np.abs(hit[:, 2]) <= LIGHT_HALF)
            t0, t1 = (lo - o) / d, (hi - o) / d
            tn = np.nanmax(np.minimum(t0, t1), axis=1)
            tf = np.nanmin(np.maximum(t0, t1), axis=1)
        hidden = cabinet_is_real & (tn <= tf) & (tf > 0) & (tn < t)
        dirs.append(d)
        lum.append(np.where(on & ~hidden, LAMP_NITS, WALL_NITS))
        frame.append(np.full(n, i))
    return (np.concatenate(dirs).astype(np.float32), np.concatenate(lum).astype(np.float32),
            np.concatenate(frame), WEIGHTS)


def test_a_box_the_probes_saw_the_lamp_past_is_dropped_one_the_lamp_was_hidden_by_is_kept():
    cabinet = _box("box_00", *CABINET)
    lamp = _lamp()
    # without the images every line counts: the cabinet hides the lamp from the three low probes
    # (75 of 300 lines, more than a tenth): dropped, as before this rule
    kept, dropped = clear_lines_of_sight([cabinet], [lamp], PROBES)
    assert [d["mesh"] for d in dropped] == ["box_00"] and "hides a light" in dropped[0]["reason"], dropped
    assert "75 of 300" in dropped[0]["reason"], dropped
    # the images: the low probes saw the cabinet, not the lamp (their samples there are the walls'
    # 1 nit, under SIGHT_SEEN_SHARE of it): their lines say nothing, the cabinet stays
    kept, dropped = clear_lines_of_sight([cabinet], [lamp], PROBES, sight=_samples(True))
    assert [k.name for k in kept] == ["box_00"] and not dropped, dropped
    # a phantom cabinet (the probes saw the lamp through where it stands) is still dropped
    kept, dropped = clear_lines_of_sight([cabinet], [lamp], PROBES, sight=_samples(False))
    assert [d["mesh"] for d in dropped] == ["box_00"] and "75 of 300" in dropped[0]["reason"], dropped
    assert WALL_NITS < SIGHT_SEEN_SHARE * LAMP_NITS


def test_the_pieces_of_one_stereo_cluster_are_dropped_together():
    lamp = _lamp()
    under = _box("box_00", [-1.7, 2.5, -0.2], [-1.3, 2.9, 0.2], {PIECE_OF_STAT: 0})   # under the lamp
    sibling = _box("box_01", [1.6, 0.0, 1.6], [2.2, 1.0, 2.2], {PIECE_OF_STAT: 0})      # its cluster's other piece
    other = _box("box_02", [1.6, 0.0, -2.2], [2.2, 1.0, -1.6], {PIECE_OF_STAT: 1})      # another cluster's piece
    whole = _box("box_03", [-2.2, 0.0, 1.6], [-1.6, 1.0, 2.2])                          # a cluster left whole
    kept, dropped = clear_lines_of_sight([under, sibling, other, whole], [lamp], PROBES, sight=_samples(False))
    assert [k.name for k in kept] == ["box_02", "box_03"], dropped
    reasons = {d["mesh"]: d["reason"] for d in dropped}
    assert "hides a light" in reasons["box_00"] and "piece of the stereo cluster of box_00" in reasons["box_01"]
