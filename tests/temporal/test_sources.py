"""Compact sources as lights: the split is energy exact and the lights reproduce the irradiance."""
import numpy as np
import pytest
from pxr import Usd, UsdLux

from usdibl.analyze import cosine_matrix
from usdibl.capture.frames import write_exr
from usdibl.errors import SettingsError
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.sh.irradiance import irradiance
from usdibl.sh.project import project_latlong
from usdibl.temporal.sources import (Source, check_sources, layer_sources, source_tracks, sources_transform,
                                     split_sources)
from usdibl.usd.stage import Provenance
from usdibl.usd.temporal_layer import SOURCES_PATH, TemporalLayer, write_temporal_layer

W = 128
SUN = np.array([0.4, 0.8, 0.45]) / np.linalg.norm([0.4, 0.8, 0.45])
SUN_COLOUR = np.array([1.0, 0.95, 0.85])


def fibonacci(n=200):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)


def sunny_sky(factor=100.0, sun=SUN, radius_deg=2.0):
    """A two-tone sky plus a sun whose irradiance is ``factor`` x the sky's at the zenith."""
    d = latlong_directions(W, W // 2, np.float64)
    dw = latlong_solid_angles(W, W // 2)
    sky = np.where(d[..., 1:2] > 0, np.array([0.6, 0.8, 1.0]), np.array([0.3, 0.25, 0.2]))
    disc = d @ sun > np.cos(np.radians(radius_deg))
    e_sky = float((sky[..., 1] * np.maximum(d[..., 1], 0) * dw).sum())
    radiance = factor * e_sky / float((disc * dw * np.maximum(d @ sun, 0)).sum())
    return (sky + disc[..., None] * radiance * SUN_COLOUR).astype(np.float32)


def _light_irradiance(sources, normals):
    return sum(np.maximum(normals @ s.direction, 0)[:, None] * s.irradiance[None, :] for s in sources)


def test_hundred_x_sun_energy_and_irradiance_exact():
    lat = sunny_sky(100.0)
    rem, found = split_sources(lat, "auto")
    assert len(found) == 1 and rem.dtype == np.float32 and rem is not lat
    s = found[0]
    assert np.degrees(np.arccos(s.direction @ SUN)) < 1.0
    dw = latlong_solid_angles(W, W // 2)[..., None]
    e_orig = (lat.astype(np.float64) * dw).sum((0, 1))
    e_rem = (rem.astype(np.float64) * dw).sum((0, 1))
    # texel level: source + filled remainder == original (float64 rounding)
    np.testing.assert_allclose(e_rem + s.power, e_orig, rtol=1e-12)
    # the light's own power (a uniform cone of the source's angle) equals the removed power
    half = np.radians(s.angle_deg / 2)
    np.testing.assert_allclose(s.irradiance * 2 / (1 + np.cos(half)), s.power, rtol=1e-6)
    normals = fibonacci()
    cmat = cosine_matrix(W, normals)
    e_truth = cmat @ lat.reshape(-1, 3).astype(np.float64)
    e_split = cmat @ rem.reshape(-1, 3).astype(np.float64) + _light_irradiance(found, normals)
    removed = np.any(rem != lat, axis=-1)
    assert 0 < removed.sum() <= s.texels   # texels where the fill equals the sky stay unchanged
    d = latlong_directions(W, W // 2, np.float64)[removed]
    sees_whole = np.all(normals @ d.T > 0, axis=1) | np.all(normals @ d.T < 0, axis=1)  # no grazing texel
    assert sees_whole.sum() >= 185
    np.testing.assert_allclose(e_split[sees_whole], e_truth[sees_whole], rtol=1e-6)
    # SH of the remainder + the light: within order-2 truncation; without the split it is far off
    coeffs = project_latlong(rem, 2)
    err_split = np.abs(irradiance(coeffs, normals) + _light_irradiance(found, normals) - e_truth) / e_truth
    err_full = np.abs(irradiance(project_latlong(lat, 2), normals) - e_truth) / e_truth
    assert np.median(err_split) < 0.05 and np.median(err_full) > 0.5


def test_no_sources_spec_returns_a_copy():
    lat = sunny_sky(100.0)
    for spec in (None, 0):
        rem, found = split_sources(lat, spec)
        assert found == () and np.array_equal(rem, lat) and rem is not lat
    assert sources_transform(None) is None and sources_transform(0) is None
    rem, found = sources_transform(1)(lat, 0)
    assert len(found) == 1


@pytest.mark.parametrize("bad", ["x", -1, 9, 1.5, True])
def test_bad_sources_spec(bad):
    with pytest.raises(SettingsError):
        check_sources(bad)


def _src(direction, e):
    d = np.asarray(direction, float)
    return Source(d / np.linalg.norm(d), np.asarray(e, float), np.asarray(e, float), 0.5, 1e-4, 3)


def test_tracks_follow_direction_and_hold_zero_when_gone():
    a, b = [0, 1, 0], [1, 0, 0]
    frames = [[_src(a, [2, 2, 2])], [_src(b, [5, 4, 3]), _src([0, 1, 0.01], [3, 3, 3])], [_src(b, [5, 4, 3])]]
    tracks = source_tracks(frames, [1.0, 2.0, 3.0])
    assert [t.name for t in tracks] == ["Source_0", "Source_1"]
    np.testing.assert_allclose(tracks[0].irradiance, [[2, 2, 2], [3, 3, 3], [0, 0, 0]])
    np.testing.assert_allclose(tracks[1].irradiance, [[0, 0, 0], [5, 4, 3], [5, 4, 3]])
    assert tracks[0].intensity[2] == 0 and np.allclose(tracks[0].colour[2], tracks[0].colour[1])
    np.testing.assert_allclose(tracks[0].directions[2], tracks[0].directions[1])
    # a rotating dome: directions go to world
    rot = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    t = source_tracks([[_src([0, 0, 1], [1, 1, 1])]], [0.0], [rot])[0]
    np.testing.assert_allclose(t.directions[0], [1, 0, 0], atol=1e-12)


def test_layer_writes_normalized_distant_lights(tmp_path):
    lat = sunny_sky(100.0)
    results = []
    for i in range(2):
        rem, found = split_sources(lat * (1 + i), 1)
        results.append(type("R", (), {"extra": found})())
    tracks = layer_sources(results, [1.0, 2.0], None)
    for name in ("a", "b"):
        write_exr(tmp_path / f"{name}.exr", np.ones((2, 4, 3), np.float32))
    layer = TemporalLayer(frames=[1, 2], fps=24.0, textures=["./a.exr", "./b.exr"], sh=[np.zeros((9, 3))] * 2,
                          sh_order=2, rotations=None, sources=tracks)
    path = write_temporal_layer(tmp_path / "t.usda", layer, Provenance(command="test"))
    stage = Usd.Stage.Open(str(path))
    light = UsdLux.DistantLight(stage.GetPrimAtPath(f"{SOURCES_PATH}/Source_0"))
    assert light and light.GetNormalizeAttr().Get() is True
    e = tracks[0].irradiance
    for t, k in ((1.0, 0), (1.5, 0), (2.0, 1)):
        inten = light.GetIntensityAttr().Get(t)
        col = np.array(light.GetColorAttr().Get(t))
        np.testing.assert_allclose(inten * col, e[k], rtol=1e-5)
    # the light shines along its local -Z: +Z is turned onto the source direction
    m = np.array(light.ComputeLocalToWorldTransform(1.0))[:3, :3]
    np.testing.assert_allclose(np.array([0, 0, 1.0]) @ m, tracks[0].directions[0], atol=1e-6)
    assert layer_sources([type("R", (), {"extra": None})()], [1.0], None) == []
