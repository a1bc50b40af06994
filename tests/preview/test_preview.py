"""usdibl.preview: tone mapping through OCIO, tiles and sheets, the focal slice, the PNG writer."""
from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.io.images import write_exr
from usdibl.preview import (auto_exposure, fit, focal_slice, pick_frames, row, temporal_sheet, to_display,
                            write_png, write_temporal_preview)
from usdibl.preview.layout import PAD
from usdibl.preview.stages import TILE_HEIGHT


def _read_png(path):
    buf = oiio.ImageBuf(str(path))
    return buf.get_pixels(oiio.UINT8), buf.spec()


def test_exposure_puts_the_median_at_mid_grey_and_the_display_does_not_depend_on_the_level():
    rng = np.random.default_rng(1)
    img = rng.lognormal(0.0, 2.0, (16, 32, 3)).astype(np.float32)
    assert auto_exposure(img * 1000) == pytest.approx(auto_exposure(img) / 1000, rel=1e-6)
    a, b = to_display(img), to_display(img * 1000)
    assert np.max(np.abs(a - b)) < 1e-5           # a dim and a bright capture look the same
    grey = np.full((1, 1, 3), 0.18, np.float32)
    assert auto_exposure(grey) == pytest.approx(1.0)


def test_highlights_keep_their_shape_instead_of_clipping():
    """Why ACES 2.0 SDR and not Un-tone-mapped: 10x, 100x and 1000x mid grey stay distinct."""
    levels = np.array([1.0, 10.0, 100.0, 1000.0], np.float32) * 0.18
    img = np.repeat(levels[None, :, None], 3, axis=2)
    out = to_display(img, exposure=1.0)[0, :, 1]
    assert np.all(np.diff(out) > 0.0) and out[-2] < 1.0, out       # the un-tone-mapped view: 1, 1, 1
    assert 0.3 < out[0] < 0.4                                        # mid grey ~0.35 in the ACES 2.0 view


def test_non_finite_and_negative_pixels_show_black():
    img = np.array([[[np.nan, 1, 1], [np.inf, 1, 1], [-5, 1, 1], [0, 0, 0]]], np.float32)
    out = to_display(img, exposure=1.0)
    assert np.all(np.isfinite(out)) and out.min() >= 0 and out.max() <= 1
    assert np.allclose(out[0, 0], out[0, 2])  # NaN and a negative both as 0 in red


def test_fit_box_average_keeps_the_mean_and_a_one_texel_sun():
    img = np.zeros((64, 128, 3), np.float32)
    img[10, 20] = 4096.0                       # a sun of one texel
    small = fit(img, 32, 16)
    assert small.shape == (16, 32, 3)
    assert small.sum() * 16 == pytest.approx(img.sum())   # 4x4 boxes: every texel counted once
    assert small[2, 5, 0] == pytest.approx(4096 / 16)
    big = fit(np.eye(2, dtype=np.float32)[..., None].repeat(3, 2), 8, 8)
    assert big.shape == (8, 8, 3) and big[0, 0, 0] == 1 and big[0, 7, 0] == 0


def test_row_sizes_and_frame_pick():
    tiles = [np.ones((64, 128, 3), np.float32)] * 3
    r = row(tiles, 32)
    assert r.shape == (32 + 2 * PAD, 3 * 64 + 4 * PAD, 3)
    assert pick_frames(7) == [0, 3, 6] and pick_frames(2) == [0, 1] and pick_frames(0) == []


def test_focal_slice_through_the_brightest_voxel():
    ijk = np.array([[1, 3, 2], [4, 3, 0], [2, 5, 1], [0, 0, 0]])
    mean = np.array([[9, 9, 9], [2, 2, 2], [1, 1, 1], [3, 3, 3]], np.float32)
    img, level = focal_slice(ijk, mean, (5, 6, 4), up=1)
    assert level == 3 and img.shape == (5, 4, 3)
    assert img[1, 2, 0] == 9 and img[4, 0, 0] == 2 and img.sum() == 3 * 11  # only the voxels at y = 3
    img_z, level_z = focal_slice(ijk, mean, (5, 6, 4), up=2)
    assert level_z == 2 and img_z.shape == (5, 6, 3)


def test_png_round_trip_and_same_bytes(tmp_path):
    rng = np.random.default_rng(2)
    rgb = rng.uniform(0, 1, (12, 20, 3)).astype(np.float32)
    write_png(tmp_path / "a.png", rgb)
    write_png(tmp_path / "b.png", rgb)
    px, spec = _read_png(tmp_path / "a.png")
    assert spec.format == oiio.UINT8 and (spec.width, spec.height, spec.nchannels) == (20, 12, 3)
    assert np.array_equal(px, np.round(rgb * 255).astype(np.uint8))
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_temporal_preview_shows_first_middle_last_with_one_exposure(tmp_path):
    files = []
    for k in range(5):
        f = tmp_path / f"t.{k}.exr"
        write_exr(f, np.full((16, 32, 3), 2.0 ** k, np.float32))  # the light doubles every frame
        files.append(f)
    out = write_temporal_preview(tmp_path / "p.png", files)
    px, spec = _read_png(out)
    assert (spec.width, spec.height) == (3 * 2 * TILE_HEIGHT + 4 * PAD, TILE_HEIGHT + 2 * PAD)
    mid = TILE_HEIGHT // 2 + PAD
    v = [int(px[mid, PAD + i * (2 * TILE_HEIGHT + PAD) + 10, 1]) for i in range(3)]
    assert v[0] < v[1] < v[2], v                  # frames 0, 2, 4: brighter over time
    sheet = temporal_sheet([np.ones((4, 8, 3), np.float32)])
    assert sheet.shape[0] == TILE_HEIGHT + 2 * PAD
