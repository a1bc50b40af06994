"""Camera raw through rawpy (LibRaw): a linear response, the white balance as shot or given,
and raw brackets merged into radiance, on synthetic DNGs of a known linear scene.

The DNGs are written here with tifffile: one CFA plane (RGGB, 16-bit), black and white
levels, a colour matrix whose camera RGB is linear sRGB (so LibRaw's sRGB output is the
scene), the as-shot neutral (1 / white balance) and the exposure time.
"""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.capture.brackets import merge_files, read_raw
from usdibl.errors import FrameError, SettingsError

tifffile = pytest.importorskip("tifffile")
pytest.importorskip("rawpy")

BLACK, WHITE = 512, 15000            # 14-bit-like sensor levels
WB = (2.0, 1.0, 1.5)                 # as-shot white balance (the camera's red and blue gains)
# XYZ -> linear sRGB (IEC 61966-2-1): DNG's ColorMatrix1 maps XYZ to camera RGB
XYZ_TO_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314], [-0.9692660, 1.8760108, 0.0415560],
                        [0.0556434, -0.2040259, 1.0572252]])


def _srational(values, den: int) -> list[int]:
    out: list[int] = []
    for v in np.ravel(values):
        out += [int(round(float(v) * den)), den]
    return out


def write_dng(path, scene: np.ndarray, exposure_time: float | None = None, wb=WB) -> None:
    """A DNG of ``scene`` (H, W, 3; white-balanced linear sRGB, 1 = the white level), mosaicked RGGB."""
    cam = np.asarray(scene, dtype=np.float64) / np.asarray(wb)
    cfa = np.empty(cam.shape[:2])
    cfa[0::2, 0::2], cfa[0::2, 1::2] = cam[0::2, 0::2, 0], cam[0::2, 1::2, 1]
    cfa[1::2, 0::2], cfa[1::2, 1::2] = cam[1::2, 0::2, 1], cam[1::2, 1::2, 2]
    raw = np.clip(np.round(BLACK + np.clip(cfa, 0, 1) * (WHITE - BLACK)), 0, 65535).astype(np.uint16)
    tags = [(50706, 1, 4, (1, 4, 0, 0), True), (50707, 1, 4, (1, 1, 0, 0), True),
            (50708, 2, 0, "usdibl synthetic", True), (33421, 3, 2, (2, 2), True), (33422, 1, 4, (0, 1, 1, 2), True),
            (50714, 3, 1, (BLACK,), True), (50717, 3, 1, (WHITE,), True),
            (50721, 10, 9, _srational(XYZ_TO_SRGB, 10000), True), (50778, 3, 1, (21,), True),
            (50728, 5, 3, _srational(1.0 / np.asarray(wb), 1000000), True),
            (271, 2, 0, "usdibl", True), (272, 2, 0, "synthetic", True)]
    if exposure_time is not None:
        tags.append((33434, 5, 1, (1, int(round(1.0 / exposure_time))), True))
    tifffile.imwrite(path, raw, photometric=32803, extratags=tags, subfiletype=0)


def _scene(shape=(64, 96), peak=0.9) -> np.ndarray:
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]] / float(shape[0])
    s = np.stack([0.1 + 0.4 * xx, 0.2 + 0.3 * yy, 0.05 + 0.2 * (xx + yy)], axis=-1)
    return s * (peak / s.max())


def test_raw_is_read_linear_with_the_as_shot_white_balance(tmp_path):
    scene = _scene()
    write_dng(tmp_path / "a.dng", scene, exposure_time=1 / 50)
    img, exp = read_raw(tmp_path / "a.dng")
    inner = (slice(4, -4), slice(4, -4))                     # AHD's border rows
    rel = np.abs(img[inner] / scene[inner] - 1.0)
    # measured: 6.1e-5 mean, 5.2e-4 worst inside (14-bit codes, AHD on a smooth scene; 0.125 on the 4-px border)
    assert img.dtype == np.float32 and rel.mean() < 5e-4 and rel.max() < 5e-3, (rel.mean(), rel.max())
    assert exp == pytest.approx(1 / 50, rel=1e-6)
    # given gains instead of the camera's: unit gains leave the sensor's (unbalanced) colour
    raw_rgb, _ = read_raw(tmp_path / "a.dng", white_balance=(1.0, 1.0, 1.0))
    want = scene / np.asarray(WB)
    assert np.abs(raw_rgb[inner] / want[inner] - 1.0).mean() < 5e-4


def test_raw_brackets_merge_to_the_scene_radiance(tmp_path):
    """A scene spanning 2.2 .. 300 (relative to the white level at 1 s), three brackets 2 stops
    apart: the merged radiance per unit exposure is the scene."""
    scene = _scene(peak=1.0) * np.exp(np.linspace(np.log(0.1), np.log(1.0), 96))[None, :, None]
    scene *= 300.0 / scene.max()
    paths = []
    for i, t in enumerate((1 / 400, 1 / 100, 1 / 25)):
        paths.append(tmp_path / f"b{i}.dng")
        write_dng(paths[-1], scene * t, exposure_time=t)
    res = merge_files(paths)
    inner = (slice(4, -4), slice(4, -4))
    rel = np.abs(res.radiance[inner] / scene[inner] - 1.0)
    # measured: 1.6e-4 mean, 1.5e-3 worst over 2.2 .. 300; 2.5e-2 worst without RAW_NEAR_CLIP (a
    # clipped green bends the demosaiced red next to it)
    assert res.response == "linear" and res.exposures == pytest.approx((1 / 400, 1 / 100, 1 / 25))
    assert rel.mean() < 1e-3 and rel.max() < 5e-3, (rel.mean(), rel.max())
    assert res.clipped_fraction == 0 and res.bracket_clipped[-1] > 0.2


def test_raw_refusals(tmp_path):
    write_dng(tmp_path / "a.dng", _scene(), exposure_time=1 / 50)
    with pytest.raises(SettingsError, match="response is 'linear'"):
        merge_files([tmp_path / "a.dng"], response="srgb")
    with pytest.raises(SettingsError, match="white balance"):
        read_raw(tmp_path / "a.dng", white_balance="tungsten")
    (tmp_path / "bad.dng").write_bytes(b"not a raw file at all" * 10)
    with pytest.raises(FrameError, match="bad.dng: cannot read camera raw"):
        read_raw(tmp_path / "bad.dng")
