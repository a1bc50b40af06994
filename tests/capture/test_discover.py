"""Finding frame sequences: patterns, ranges, gaps and header metadata."""
from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.capture.discover import discover, parse_frame_name, read_header
from usdibl.errors import CaptureError


def _exr(path, w=8, h=4, fps=None, chroma=None):
    spec = oiio.ImageSpec(w, h, 3, "float")
    if fps:
        spec.attribute("FramesPerSecond", oiio.TypeDesc("rational"), fps)
    if chroma:
        spec.attribute("chromaticities", oiio.TypeDesc("float[8]"), chroma)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.zeros((h, w, 3), np.float32)) and out.close()


def test_padded_sequence_with_gaps_and_headers(tmp_path):
    (tmp_path / "probe").mkdir()
    for f in (1001, 1002, 1003, 1005, 1006, 1009):
        _exr(tmp_path / "probe" / f"probe.{f}.exr", fps=(24000, 1001))
    seqs = discover(tmp_path)
    s = seqs[0]
    assert s.pattern == "probe/probe.####.exr"
    assert (s.first, s.last, len(s.frames)) == (1001, 1009, 6)
    assert s.gaps == ((1004, 1004), (1007, 1008)) and s.missing == 3
    h = s.header
    assert (h.width, h.height, h.channels, h.pixel_type) == (8, 4, ("R", "G", "B"), "float")
    assert h.fps == pytest.approx(23.976, abs=1e-3)
    assert h.color_space == "lin_rec709_scene"
    assert "1004" in s.describe() and "1007-1008" in s.describe()


def test_unpadded_printf_and_mismatched_headers(tmp_path):
    for f in (8, 9, 10, 11):
        _exr(tmp_path / f"shot_{f}.exr", w=16 if f == 10 else 8)
    (s,) = discover(tmp_path)
    assert s.pattern == "shot_%d.exr" and s.padding == 0 and s.contiguous
    assert len(s.mismatched) == 1 and s.mismatched[0].startswith("shot_10.exr: 16x4")


def test_chromaticities_name_the_space(tmp_path):
    ap1 = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)
    _exr(tmp_path / "a.0001.exr", chroma=ap1)
    assert read_header(tmp_path / "a.0001.exr").color_space == "lin_ap1_scene"
    odd = (0.7, 0.3, 0.2, 0.7, 0.1, 0.1, 0.3, 0.3)
    _exr(tmp_path / "b.0001.exr", chroma=odd)
    h = read_header(tmp_path / "b.0001.exr")
    assert h.color_space is None and "match no known" in h.color_source


def test_names_steps_and_refusals(tmp_path):
    assert parse_frame_name("probe.1001.exr") == ("probe.", "1001", ".", "exr")
    assert parse_frame_name("notes.txt") is None
    for f in (1, 3, 5, 7):
        _exr(tmp_path / f"s.{f:03d}.exr")
    (s,) = discover(tmp_path)
    assert s.pattern == "s.###.exr" and s.step == 2 and s.gaps == () and not s.contiguous
    with pytest.raises(CaptureError, match="not a folder"):
        discover(tmp_path / "s.001.exr")
