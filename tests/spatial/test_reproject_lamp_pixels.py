"""A lamp's own pixels beyond its fitted outline (``reprojection.gather.LAMP_PIXELS``): an analytic
30 cm-radius disk lamp (1000 nits) 3 mm in front of a 1-nit wall, fitted as the square of the same
area (53 cm), the lamp's four crescents beyond the square up to 3.6 cm wide; rays from four
positions in front of the wall. Without the rule the crescents are painted on the wall and the fill
carries them under the square, where a renderer adds them to the light (family seeds 4 and 13 at
full size: the texture under the light read 249 and 14.6 nits over walls of 0.9 and 1.2)."""
import numpy as np
import pytest

from usdibl.spatial.geometry import SurfaceMesh, rectangle_mesh
from usdibl.spatial.light import AreaLight
from usdibl.spatial.reprojection import gather
from usdibl.spatial.reproject import build_atlas, reproject

_LUM = np.array([0.2126, 0.7152, 0.0722])
R_DISK = 0.3


@pytest.fixture(scope="module")
def disk_as_square():
    rng = np.random.default_rng(3)
    pts, tri = rectangle_mesh([-1.0, -1.0, 0.0], [2.0, 0, 0], [0, 2.0, 0])  # the wall z = 0, facing +Z
    atlas = build_atlas(SurfaceMesh("wall", pts, tri, "room"), 0.02)
    side = np.sqrt(np.pi) * R_DISK
    m = np.eye(4)
    m[:3, 2], m[:3, 3] = [0, 0, -1.0], [0, 0, 0.003]  # emits along +Z (local -Z is the emission)
    light = AreaLight(name="L", world_from_light=m, width=side, height=side, radius=0.5 * np.hypot(side, side),
                      radiance=np.full(3, 1000.0, np.float32))
    origins = np.array([[0.4, 0.3, 2.5], [-0.5, 0.2, 2.2], [0.1, -0.4, 2.8], [-0.2, 0.5, 3.0]])
    targets = np.c_[rng.uniform(-0.9, 0.9, 40000), rng.uniform(-0.9, 0.9, 40000), np.zeros(40000)]
    o = origins[np.arange(len(targets)) % len(origins)]
    d = targets - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    on_disk = np.hypot(targets[:, 0], targets[:, 1]) <= R_DISK
    rad = np.repeat(np.where(on_disk, 1000.0, 1.0)[:, None], 3, axis=1).astype(np.float32)
    sa = np.full(len(o), (2 * np.pi / 512) ** 2)  # a 512-wide panorama's pixels: 3 cm at 2.5 m
    return atlas, light, o, d, rad, sa


def _under_and_beside(rep, atlas, light):
    """Mean luminance of the wall under the square and the brightest texel beside it."""
    w = atlas.texel_world
    y = rep.textures[0].radiance.astype(np.float64) @ _LUM
    half = 0.5 * light.width
    under = atlas.chart & (np.abs(w[..., 0]) < half - 0.02) & (np.abs(w[..., 1]) < half - 0.02)
    beside = atlas.chart & (np.maximum(np.abs(w[..., 0]), np.abs(w[..., 1])) > half + 0.02)
    return float(y[under].mean()), float(y[beside].max())


def test_the_lamps_crescents_are_not_painted_on_the_wall(disk_as_square, monkeypatch):
    """With the rule the wall keeps its 1 nit under and beside the light (under: measured 1.0,
    beside: brightest 1.0); without it the crescents paint it (measured: under 85 nits, beside 1000)."""
    atlas, light, o, d, rad, sa = disk_as_square
    monkeypatch.setattr(gather, "LAMP_PIXELS", False)
    off = _under_and_beside(reproject([atlas], [light], o, d, rad, solid_angle=sa), atlas, light)
    monkeypatch.setattr(gather, "LAMP_PIXELS", True)
    rep = reproject([atlas], [light], o, d, rad, solid_angle=sa)
    on = _under_and_beside(rep, atlas, light)
    assert on[0] == pytest.approx(1.0, abs=0.05) and on[1] < 1.5
    assert off[0] > 20.0 and off[1] > 500.0  # the failure the rule removes
    assert rep.light_stats[0]["samples"] > 1000


def test_a_bright_wall_beside_a_dim_lamp_is_kept(disk_as_square, monkeypatch):
    """A wall at 20 % of the lamp (under the 25 % share) right beside it is the wall's: kept."""
    atlas, light, o, d, rad, sa = disk_as_square
    monkeypatch.setattr(gather, "LAMP_PIXELS", True)
    lit = np.where(rad > 500.0, rad, np.float32(200.0))
    rep = reproject([atlas], [light], o, d, lit, solid_angle=sa)
    w = atlas.texel_world
    y = rep.textures[0].radiance.astype(np.float64) @ _LUM
    beside = atlas.chart & (np.maximum(np.abs(w[..., 0]), np.abs(w[..., 1])) > 0.5 * light.width + 0.05)
    assert np.median(y[beside]) == pytest.approx(200.0, rel=0.02)
