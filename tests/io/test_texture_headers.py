"""Texture headers (issue 14): the lat-long EXRs state their convention and chromaticities, the
--texture-format tx files are maketx lat-long environment maps; both are byte-identical on a rerun
and give a texture system the radiance of the right direction."""
from __future__ import annotations

import hashlib
import os

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.io.images import LATLONG_CONVENTION, chromaticities, read_image, write_latlong_texture
from usdibl.io.tx import TX_DATETIME, TX_LATLONG, make_tx, make_tx_textures, tx_name
from usdibl.probe.latlong import latlong_directions

W = 128
BT709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)      # ITU-R BT.709 primaries, D65
ACESCG = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)  # AP1 primaries, ACES white


def _smooth(d: np.ndarray) -> np.ndarray:
    """A smooth, asymmetric radiance (every axis and a cross term)."""
    v = 1.0 + 0.5 * d[..., 0] + 0.3 * d[..., 1] + 0.2 * d[..., 2] + 0.4 * d[..., 0] * d[..., 2]
    return (v[..., None] * np.array([1.0, 0.8, 0.6])).astype(np.float32)


def _attrs(path) -> dict:
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    out = {a.name: a.value for a in spec.extra_attribs}
    out["_format"], out["_tile"] = spec.format, spec.tile_width
    levels = 0
    while inp.seek_subimage(0, levels):
        levels += 1
    out["_levels"] = levels
    inp.close()
    return out


def _sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture()
def smooth_exr(tmp_path):
    img = _smooth(latlong_directions(W, W // 2, np.float64))
    return write_latlong_texture(tmp_path / "sky.exr", img), img


def test_latlong_exr_header_chromaticities_and_same_pixels(smooth_exr, tmp_path):
    path, img = smooth_exr
    a = _attrs(path)
    np.testing.assert_allclose(a["chromaticities"], BT709, atol=1e-6)
    assert a["usdibl:latlong"] == LATLONG_CONVENTION and a["textureformat"] == "Plain Texture"
    assert not {"DateTime", "Software", "envmap", "oiio:sampleborder"} & set(a)
    np.testing.assert_array_equal(read_image(path), img)   # the pixels are unchanged
    ap1 = _attrs(write_latlong_texture(tmp_path / "ap1.exr", img, colour_space="lin_ap1_scene"))
    np.testing.assert_allclose(ap1["chromaticities"], ACESCG, atol=1e-5)
    assert "chromaticities" not in _attrs(write_latlong_texture(tmp_path / "x.exr", img, colour_space="data"))
    assert chromaticities("lin_rec709_scene") == pytest.approx(BT709)


def test_latlong_exr_rerun_is_byte_identical(smooth_exr, tmp_path):
    path, img = smooth_exr
    again = write_latlong_texture(tmp_path / "again.exr", img)
    assert _sha(path) == _sha(again)


def test_openexr_reads_the_headers(smooth_exr, tmp_path):
    OpenEXR = pytest.importorskip("OpenEXR")
    path, _ = smooth_exr
    h = OpenEXR.File(str(path)).header()
    np.testing.assert_allclose(h["chromaticities"], BT709, atol=1e-6)
    assert h["usdibl:latlong"] == LATLONG_CONVENTION and "envmap" not in h
    tx = make_tx(path, tmp_path / "sky.tx")
    t = OpenEXR.File(str(tx)).header()
    assert t["envmap"] == OpenEXR.ENVMAP_LATLONG and t["textureformat"] == "LatLong Environment"
    assert t["wrapmodes"] == "periodic,clamp" and t["capDate"] == TX_DATETIME
    np.testing.assert_allclose(t["chromaticities"], BT709, atol=1e-6)


def test_tx_is_a_float_mipmapped_latlong_environment(smooth_exr, tmp_path):
    path, _ = smooth_exr
    a = _attrs(make_tx(path, tmp_path / "sky.tx"))
    assert a["_format"] == oiio.FLOAT and a["_tile"] == 64 and a["_levels"] == 8   # 128x64 .. 1x1
    assert a["textureformat"] == "LatLong Environment" and a["oiio:updirection"] == "y"
    assert a["wrapmodes"] == "periodic,clamp" and a["usdibl:latlong"] == TX_LATLONG
    np.testing.assert_allclose(a["chromaticities"], BT709, atol=1e-6)
    assert "Software" not in a


def test_tx_rerun_is_byte_identical_even_when_the_source_is_newer(smooth_exr, tmp_path):
    path, _ = smooth_exr
    first = _sha(make_tx(path, tmp_path / "a.tx"))
    os.utime(path, (1.0e9, 1.0e9))   # maketx would stamp the source's time: it must not
    assert _sha(make_tx(path, tmp_path / "b.tx")) == first


def test_texture_system_sees_the_radiance_by_direction(smooth_exr, tmp_path):
    # OpenImageIO's environment() lookup (a renderer's texture system) against the analytic sky
    path, _ = smooth_exr
    tx = make_tx(path, tmp_path / "sky.tx")
    ts = oiio.TextureSystem()
    opt = oiio.TextureOpt()
    opt.mipmode = oiio.MipMode(1)   # level 0, bilinear
    d = np.random.default_rng(0).standard_normal((300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    truth = _smooth(d)
    for f, tol in ((path, 0.004), (tx, 0.02)):
        got = np.array([ts.environment(str(f), opt, tuple(v), (0, 0, 0), (0, 0, 0), 3) for v in d])
        # measured at W = 128: EXR 0.14% (bilinear on texel centres), tx 1.2% (maketx's resampling)
        assert np.abs(got / truth - 1).max() < tol, f


def test_make_tx_textures_converts_each_texture_once(smooth_exr, tmp_path):
    path, _ = smooth_exr
    got = make_tx_textures(["./sky.exr", "./sky.exr"], tmp_path, "tx")
    assert got == ["./sky.tx", "./sky.tx"] and (tmp_path / "sky.tx").is_file()
    assert make_tx_textures(["./sky.exr"], tmp_path, "exr") == ["./sky.exr"]
    assert tx_name("./t/probe.1001.exr") == "./t/probe.1001.tx"
    from usdibl.errors import FrameError, SettingsError

    with pytest.raises(SettingsError, match="--texture-format"):
        make_tx_textures(["./sky.exr"], tmp_path, "png")
    with pytest.raises(FrameError, match="missing.exr"):
        make_tx(tmp_path / "missing.exr", tmp_path / "missing.tx")
    assert not list(tmp_path.glob("*missing*"))
