import os

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.capture.frames import apply_pixel_policy, read_image, write_exr, write_latlong_texture
from usdibl.errors import FrameError


def test_pixel_policy_repairs_and_counts():
    img = np.ones((8, 8, 3), np.float32)
    img[2, 2, 0] = np.nan
    img[4, 4, 1] = np.inf
    img[6, 6, 2] = -np.inf
    img[0, 0] = -0.5
    out, rep = apply_pixel_policy(img)
    assert (rep.nan, rep.pos_inf, rep.neg_inf, rep.negative, rep.total) == (1, 1, 1, 3, 6)
    assert np.all(np.isfinite(out)) and out.min() >= 0
    # non-finite values take the mean of their finite 3x3 neighbours (all 1 here)
    assert out[2, 2, 0] == 1 and out[4, 4, 1] == 1 and out[6, 6, 2] == 1
    assert np.all(out[0, 0] == 0)
    assert np.isnan(img[2, 2, 0])  # the input is not modified


def test_pixel_policy_keeps_highlights_and_clean_frames_untouched():
    img = np.full((4, 4, 3), 1e-6, np.float32)
    img[1, 1] = 1e29  # 1e29 nits (below FINITE_BOUND): a highlight is never clipped
    out, rep = apply_pixel_policy(img)
    assert rep.total == 0 and out[1, 1, 0] == np.float32(1e29)


def test_all_nan_frame_becomes_black_and_is_counted():
    out, rep = apply_pixel_policy(np.full((3, 3, 3), np.nan, np.float32))
    assert rep.nan == 27 and np.all(out == 0)


def test_keep_negative_policy_repairs_only_non_finite():
    img = np.full((4, 4, 3), -0.25, np.float32)
    img[1, 1, 1] = np.nan
    out, rep = apply_pixel_policy(img, "keep-negative")
    assert rep.negative == 47 and rep.nan == 1
    assert out[1, 1, 1] == np.float32(-0.25) and out.min() == np.float32(-0.25)


def test_reject_policy():
    img = np.ones((2, 2, 3), np.float32)
    img[0, 0, 0] = np.nan
    with pytest.raises(FrameError, match="frame.exr: 1 NaN"):
        apply_pixel_policy(img, "reject", "frame.exr")


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(FrameError, match="missing.exr: frame not found"):
        read_image(tmp_path / "missing.exr")
    bad = tmp_path / "garbage.exr"
    bad.write_bytes(b"this is not an image")
    with pytest.raises(FrameError, match="garbage.exr"):
        read_image(bad)
    empty = tmp_path / "empty.exr"
    empty.write_bytes(b"")
    with pytest.raises(FrameError, match="empty.exr"):
        read_image(empty)
    good = write_exr(tmp_path / "good.exr", np.ones((64, 64, 3), np.float32))
    data = good.read_bytes()
    trunc = tmp_path / "trunc.exr"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(FrameError, match="trunc.exr"):
        read_image(trunc)


def test_grey_and_rgba_inputs(tmp_path):
    write_exr(tmp_path / "g.exr", np.full((4, 5, 1), 2.0, np.float32))
    g = read_image(tmp_path / "g.exr")
    assert g.shape == (4, 5, 3) and np.all(g == 2.0)
    write_exr(tmp_path / "a.exr", np.full((4, 5, 4), 3.0, np.float32))
    assert read_image(tmp_path / "a.exr").shape == (4, 5, 3)


def test_texture_is_float32_tiled_mipmapped_lossless(tmp_path):
    rng = np.random.default_rng(0)
    img = (rng.random((64, 128, 3)) * 1e5).astype(np.float32)  # above half-float's 65504
    p = write_latlong_texture(tmp_path / "t.exr", img)
    inp = oiio.ImageInput.open(str(p))
    spec = inp.spec()
    assert spec.format == oiio.FLOAT and spec.tile_width == 64 and spec.getattribute("compression") == "zip"
    levels = 0
    while inp.seek_subimage(0, levels):
        levels += 1
    inp.close()
    assert levels == 8   # 128x64 down to 1x1
    np.testing.assert_array_equal(read_image(p), img)
    assert not list(tmp_path.glob(".t.*"))  # no temporary left behind
    from usdibl.io.staging import default_file_mode
    assert os.stat(p).st_mode & 0o777 == default_file_mode()


def test_texture_reads_back_through_openimageio_texture_system(tmp_path):
    # a renderer's view: OIIO's TextureSystem finds the texel at level 0 and the 2x2 box mean one level up
    rng = np.random.default_rng(2)
    img = (rng.random((64, 128, 3)) * 100).astype(np.float32)
    p = str(write_latlong_texture(tmp_path / "t.exr", img))
    ts = oiio.TextureSystem()
    opt = oiio.TextureOpt()
    opt.mipmode = oiio.MipMode(1)   # no MIP: level 0, bilinear
    got = np.array(ts.texture(p, opt, 20.5 / 128, 10.5 / 64, 0, 0, 0, 0, 3))
    np.testing.assert_allclose(got, img[10, 20], rtol=1e-6)
    lvl1 = read_image_level(p, 1)
    np.testing.assert_allclose(lvl1[5, 10], img[10:12, 20:22].mean(axis=(0, 1)), rtol=1e-6)


def read_image_level(path, level):
    inp = oiio.ImageInput.open(path)
    inp.seek_subimage(0, level)
    spec = inp.spec()
    px = inp.read_image(0, level, 0, 3, "float").reshape(spec.height, spec.width, 3)
    inp.close()
    return px


def test_load_probe_frame_digest_choice(tmp_path):
    import hashlib

    from usdibl.capture.frames import load_probe_frame
    from usdibl.capture.manifest import load_capture
    from usdibl.errors import SettingsError
    from usdibl_samples.environment import write_environment_capture

    write_environment_capture(np.full((8, 16, 3), 0.5, np.float32), tmp_path / "cap", frames=range(1, 3), size=16,
                              supersample=1)
    cap = load_capture(tmp_path / "cap")
    img, rep, dig = load_probe_frame(cap, 1)
    want = "blake2b:" + hashlib.blake2b(cap.probe.images[1].read_bytes(), digest_size=16).hexdigest()
    assert dig == want
    img2, rep2, dig2 = load_probe_frame(cap, 1, digest="none")
    assert dig2 == "none" and np.array_equal(img, img2) and rep == rep2
    with pytest.raises(SettingsError, match="frame digest"):
        load_probe_frame(cap, 1, digest="md5")
