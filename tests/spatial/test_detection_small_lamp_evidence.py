"""Small lamps by the fit's evidence (light_extraction.energy.small_lamp): a lamp under
``min_energy_share`` of the *captured* energy (the walls carry most of it) but over that share of
the *lit* energy is kept when its fit says lamp; a bright wall patch of the same share, barely over
the threshold, is not.

Analytic room (6 x 3 x 6 m, walls 1 nit, 8 lat-longs of 128 px, 2 x 2 supersampled): a wall disk
lamp of 15 cm radius and 40 nits, and a 1.8 x 1.3 m patch of another wall at 3 nits. The threshold
is given (2 nits) and ``min_energy_share`` raised to 10 %, so both carry 1 - 3 % of the captured
energy (under the bar) and about half of the lit energy each (over it): only the contrast over the
threshold tells them apart (40 / 2 = 20 x against 1.5 x).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import usdibl.spatial.light_extraction.energy as energy
from usdibl.evaluation.family import match_lights
from usdibl.spatial.focal_volume import GridSpec, build_focal_volume
from usdibl.spatial.lights import LightSettings, extract_lights
from usdibl.spatial.radiance_samples import RadianceSamples

LUM = np.array([0.2126, 0.7152, 0.0722])
ROOM = (np.array([-3.0, 0.0, -3.0]), np.array([3.0, 3.0, 3.0]))
WIDTH = 128
LAMP_C = np.array([2.3, 2.1, -3.0])        # a disk on the wall z = -3, facing +z
LAMP_R = 0.2
LAMP_Y = 40.0
PATCH = (-3.0, (0.6, 2.4), (-1.6, -0.3))     # on the wall x = -3: y and z ranges
PATCH_Y = 3.0
WALL_Y = 1.0
TAU = 2.0
SHARE = 0.10


def _probes() -> np.ndarray:
    g = np.array([-0.9, 0.9])
    return np.array([[0.5 + x, 1.5 + 0.5 * y, -0.6 + z] for x in g for y in g for z in g])


def _radiance(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Luminance along the rays: the wall they leave the box through, its patch or its lamp."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(d > 0, (ROOM[1] - o) / d, np.inf)
        t_lo = np.where(d < 0, (ROOM[0] - o) / d, np.inf)
    t = np.minimum(t_hi, t_lo).min(axis=1)
    p = o + t[:, None] * d
    x0, (y0, y1), (z0, z1) = PATCH
    patch = (np.abs(p[:, 0] - x0) < 1e-6) & (p[:, 1] >= y0) & (p[:, 1] <= y1) & (p[:, 2] >= z0) & (p[:, 2] <= z1)
    disk = (np.abs(p[:, 2] - LAMP_C[2]) < 1e-6) & (np.hypot(p[:, 0] - LAMP_C[0], p[:, 1] - LAMP_C[1]) <= LAMP_R)
    return np.where(disk, LAMP_Y, np.where(patch, PATCH_Y, WALL_Y))


def _capture() -> RadianceSamples:
    from usdibl.probe.latlong import latlong_directions

    h = WIDTH // 2
    d_c = latlong_directions(WIDTH, h, np.float64).reshape(-1, 3)
    sub = [latlong_directions(2 * WIDTH, 2 * h, np.float64)[i::2, j::2].reshape(-1, 3) for i in (0, 1) for j in (0, 1)]
    o_all, y_all, f_all = [], [], []
    for k, p in enumerate(_probes()):
        o = np.repeat(p[None], d_c.shape[0], 0)
        o_all.append(o)
        y_all.append(sum(_radiance(o, s) for s in sub) / 4.0)
        f_all.append(np.full(d_c.shape[0], k))
    lat = np.arcsin(np.clip(d_c[:, 1], -1, 1))
    sa = np.cos(lat) * (2 * math.pi / WIDTH) * (math.pi / h)
    y = np.concatenate(y_all)
    n = len(o_all)
    return RadianceSamples(np.concatenate(o_all), np.tile(d_c, (n, 1)).astype(np.float32),
                           np.repeat(y[:, None], 3, 1).astype(np.float32), np.tile(sa, n).astype(np.float32),
                           np.concatenate(f_all).astype(np.int32))


@pytest.fixture(scope="module")
def scene():
    s = _capture()
    grid = GridSpec.from_bounds(tuple(ROOM[0]), tuple(ROOM[1]), 0.1)
    return s, build_focal_volume(s.origins, s.dirs, s.radiance, grid, threads=2)


def _extract(scene, on: bool, monkeypatch):
    s, vol = scene
    monkeypatch.setattr(energy, "SMALL_LAMPS", on)
    settings = LightSettings(threshold=TAU, min_energy_share=SHARE, room_bounds=(tuple(ROOM[0]), tuple(ROOM[1])))
    return extract_lights(vol, s, settings)


def _on_patch(seed, tol: float = 0.3) -> bool:
    """Whether a seed lies within ``tol`` of the patch (the focal volume's voxels in front of it)."""
    x0, (y0, y1), (z0, z1) = PATCH
    p = np.asarray(seed)
    return abs(p[0] - x0) < tol and y0 - tol <= p[1] <= y1 + tol and z0 - tol <= p[2] <= z1 + tol


def test_small_lamp_kept_bright_wall_patch_of_the_same_share_rejected(scene, monkeypatch):
    off = _extract(scene, False, monkeypatch)
    on = _extract(scene, True, monkeypatch)
    # off: both fitted and both skipped for their share of the captured energy (under 10 %)
    skip = {tuple(np.round(k.seed, 1)): k for k in off.skipped if "below min_energy_share" in k.reason}
    lamp_skip = [k for k in skip.values() if np.linalg.norm(np.asarray(k.seed) - LAMP_C) < 0.3]
    patch_skip = [k for k in skip.values() if _on_patch(k.seed)]
    assert lamp_skip and patch_skip and not off.lights
    e_lamp, e_patch = lamp_skip[0].energy_share, max(k.energy_share for k in patch_skip)
    assert 0.005 < e_lamp < SHARE and 0.005 < e_patch < SHARE          # about the same share
    assert 0.5 < e_patch / e_lamp < 2.0
    # on: the lamp is kept (within the family's match tolerances), the patch is not
    assert len(on.lights) == 1, [x.describe() for x in on.lights]
    lamp = on.lights[0]
    assert "small-lamp" in lamp.flags and lamp.stats["power_share"] == pytest.approx(1.0)     # the only light
    truth = [{"name": "disk", "shape": "disk", "centre": LAMP_C.tolist(), "normal": [0.0, 0.0, 1.0],
              "area": math.pi * LAMP_R ** 2, "luminance": LAMP_Y, "energy_share": 1.0}]
    got = [{"name": "Light_1", "shape": lamp.shape, "centre": lamp.centre.tolist(),
            "normal": lamp.emission_direction.tolist(), "area": float(lamp.area),
            "luminance": float(np.asarray(lamp.radiance) @ LUM),
            "power": float(np.asarray(lamp.radiance) @ LUM * lamp.area)}]
    m = match_lights(truth, got)
    assert m["recall"] == 1.0, m["per_light"]
    why = [k.reason for k in on.skipped if _on_patch(k.seed) and "below min_energy_share" in k.reason]
    assert why and all("x the threshold" in r for r in why), why
