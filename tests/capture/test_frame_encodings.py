"""Manifest encodings and exposure fields applied by the frame loader: log-, PQ- and
HLG-encoded frames of a known linear frame, pulled by an EV offset and an ND filter and
white-balanced, land in absolute linear units through load_probe_frame and `usdibl temporal`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from usdibl.capture.encodings import encode, encoding
from usdibl.capture.frames import load_probe_frame
from usdibl.capture.manifest import Exposure, load_capture
from usdibl.errors import CaptureError
from usdibl.io.images import read_image, write_exr

WS = "lin_rec709_scene"
#: (encoding, logc3_ei, ev_offset, nd_stops, white balance): each within its curve's range for
#: a truth frame of 0.01 .. 4 (HLG encodes at most 1: the frame is pulled 3 stops)
CASES = [("arri_logc3", 1600, 1.0, 2.0, (1.6, 1.0, 0.7)), ("sony_slog3", None, 0.5, 1.0, (1.2, 1.0, 1.3)),
         ("red_log3g10", None, -1.0, 3.0, None), ("canon_log3", None, 2.0, 0.0, (0.8, 1.0, 1.25)),
         ("pq", None, -6.0, 0.0, None), ("hlg", None, 1.0, 2.0, (1.1, 1.0, 0.9))]


def _truth(seed: int = 7, shape=(12, 16)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.exp(rng.uniform(np.log(0.01), np.log(4.0), (*shape, 3))).astype(np.float32)


def _capture(root: Path, frames: list[np.ndarray], probe_fields: dict) -> Path:
    (root / "probe").mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        write_exr(root / "probe" / f"probe.{i + 1:04d}.exr", f)
    probe = {"projection": "latlong", "images": "probe/probe.####.exr", "frames": [1, len(frames)], **probe_fields}
    manifest = {"usdibl_capture": 1, "name": "enc", "color_space": WS, "fps": 25, "probe": probe}
    (root / "capture.json").write_text(json.dumps(manifest))
    return root / "capture.json"


def _recorded(truth: np.ndarray, name: str, ei, ev: float, nd: float, wb) -> np.ndarray:
    """What the camera wrote: truth in its gamut, 2^-(ev+nd) of the light, before white balance, encoded."""
    import colour

    gamut = encoding(name).gamut
    cam = truth.astype(np.float64)
    if gamut:
        cam = colour.RGB_to_RGB(cam, colour.RGB_COLOURSPACES["ITU-R BT.709"], colour.RGB_COLOURSPACES[gamut],
                                chromatic_adaptation_transform="CAT02")
    cam = cam / 2.0 ** (ev + nd) / (np.asarray(wb) if wb else 1.0)
    return encode(cam, name, logc3_ei=ei).astype(np.float32)


@pytest.mark.parametrize("name,ei,ev,nd,wb", CASES, ids=[c[0] for c in CASES])
def test_encoded_pulled_frames_land_in_absolute_units(tmp_path, name, ei, ev, nd, wb):
    truth = _truth()
    fields = {"encoding": name, "ev_offset": ev, "nd_stops": nd, **({"logc3_ei": ei} if ei else {}),
              **({"white_balance": list(wb)} if wb else {})}
    cap = load_capture(_capture(tmp_path, [_recorded(truth, name, ei, ev, nd, wb)], fields))
    assert cap.probe.encoding == name and cap.probe.exposure == Exposure(ev, nd, tuple(wb) if wb else None)
    img, report, _ = load_probe_frame(cap, 0)
    rel = np.abs(img.astype(np.float64) / truth - 1.0)
    # float32 code values: median error ~2e-7; the worst, 1.6e-4, is LogC3 EI 1600 on its linear toe
    assert report.total == 0 and img.dtype == np.float32
    assert rel.max() < 3e-4, (name, rel.max())
    # without the exposure fields the frame is 2^(ev+nd) too dark: the fields are what is applied
    bare = load_probe_frame(load_capture(_capture(tmp_path / "bare", [_recorded(truth, name, ei, 0, 0, None)],
                                                  {"encoding": name, **({"logc3_ei": ei} if ei else {})})), 0)[0]
    assert np.abs(bare / truth - 1.0).max() < 2e-4


def test_per_frame_exposure_overrides(tmp_path):
    truth = _truth(3)
    frames = [_recorded(truth, "sony_slog3", None, 1.0, 0.0, None),
              _recorded(truth, "sony_slog3", None, 3.0, 2.0, (1.5, 1.0, 0.75))]
    path = _capture(tmp_path, frames, {"encoding": "S-Log3", "ev_offset": 1.0,
                                       "exposures": [{"frame": 2, "ev_offset": 3.0, "nd_stops": 2.0,
                                                      "white_balance": [1.5, 1.0, 0.75]}]})
    cap = load_capture(path)
    assert cap.probe.exposure_of(1) == Exposure(1.0, 0.0, None)
    assert cap.probe.exposure_of(2) == Exposure(3.0, 2.0, (1.5, 1.0, 0.75))
    for i in range(2):
        img = load_probe_frame(cap, i)[0]
        assert np.abs(img / truth - 1.0).max() < 2e-4, i


def test_linear_frames_without_fields_are_read_unchanged(tmp_path):
    truth = _truth(5)
    cap = load_capture(_capture(tmp_path, [truth], {}))
    assert cap.probe.encoding == "linear" and cap.probe.exposure.is_identity and cap.probe.mask is None
    assert np.array_equal(load_probe_frame(cap, 0)[0], read_image(cap.probe.images[0]))


@pytest.mark.parametrize("fields,where,what", [
    ({"encoding": "logc9"}, "probe.encoding", "known: linear, srgb, arri_logc3"),
    ({"encoding": "slog3", "logc3_ei": 800}, "probe.logc3_ei", "arri_logc3 only"),
    ({"encoding": "logc3", "logc3_ei": 900}, "probe.logc3_ei", "must be one of 160"),
    ({"ev_offset": 40}, "probe.ev_offset", "[-20, 20]"),
    ({"nd_stops": -1}, "probe.nd_stops", "[0, 20]"),
    ({"white_balance": [1, 0, 1]}, "probe.white_balance", "three gains"),
    ({"white_balance": [1, 1]}, "probe.white_balance", "three gains"),
    ({"exposures": [{"frame": 9, "ev_offset": 1}]}, "probe.exposures[0].frame", "not one of the probe's frames"),
    ({"exposures": [{"frame": 1}, {"frame": 1}]}, "probe.exposures[1].frame", "listed twice"),
    ({"exposures": [{"frame": 1, "nd_stops": 99}]}, "probe.exposures[0].nd_stops", "[0, 20]"),
    ({"mask": 3}, "probe.mask", "must be str"),
])
def test_bad_fields_name_manifest_and_field(tmp_path, fields, where, what):
    path = _capture(tmp_path, [_truth()], fields)
    with pytest.raises(CaptureError) as e:
        load_capture(path)
    msg = str(e.value)
    assert str(path) in msg and f"'{where}'" in msg and what in msg, msg


def test_temporal_of_logc3_frames_is_in_absolute_units(tmp_path):
    """A mirror ball of a constant world (2.0, 1.5, 1.0) filmed in LogC3 EI 800, 2 stops under
    behind an ND 0.6 (2 stops): the dome's textures and SH DC hold the world's radiance."""
    from usdibl.cli import main
    from usdibl_samples.environment import write_environment_capture

    world = np.array([2.0, 1.5, 1.0], np.float32)
    cap = write_environment_capture(np.broadcast_to(world, (16, 32, 3)).copy(), tmp_path / "cap", frames=range(1, 4),
                                    size=32, supersample=1, reflectance=(0.6, 0.6, 0.6)).manifest
    for p in sorted((tmp_path / "cap" / "probe").iterdir()):
        write_exr(p, _recorded(read_image(p), "arri_logc3", None, 2.0, 2.0, None))
    data = json.loads(Path(cap).read_text())
    data["probe"].update(encoding="ARRI LogC3", ev_offset=2.0, nd_stops=2.0)
    Path(cap).write_text(json.dumps(data))
    assert main(["temporal", str(cap), "-o", str(tmp_path / "out"), "--width", "16", "-q"]) == 0
    tex = read_image(tmp_path / "out" / "textures" / "probe.0002.exr")
    rel = np.abs(tex.reshape(-1, 3).mean(axis=0) / world - 1.0)
    assert rel.max() < 1e-3, rel  # measured 2.1e-6 (worst texel, 16 x 8, seedless constant world)


@pytest.mark.parametrize("header,is_float,want", [
    ("ARRI LogC3 (EI800)", True, "arri_logc3"), ("S-Log3 S-Gamut3.Cine", True, "sony_slog3"),
    ("Log3G10 REDWideGamutRGB", False, "red_log3g10"), ("CanonLog3 CinemaGamut D55", True, "canon_log3"),
    ("Rec.2100-PQ - Display", False, "pq"), ("Rec.2100-HLG - Display", False, "hlg"),
    ("ACEScg", True, "linear"), (None, True, "linear"), (None, False, "srgb")])
def test_guess_encoding(header, is_float, want):
    from usdibl.capture.encodings import guess_encoding

    assert guess_encoding(header, is_float)[0] == want


def test_capture_init_writes_the_encoding_it_guessed(tmp_path):
    import OpenImageIO as oiio

    from usdibl.capture.manifest_init import init_manifest

    truth = _truth(11, (8, 16))
    (tmp_path / "shot").mkdir()
    for f in (1, 2):
        spec = oiio.ImageSpec(16, 8, 3, oiio.FLOAT)
        spec.attribute("colorInteropID", "ARRI LogC3 (EI800)")  # what OpenImageIO 3 writes for oiio:ColorSpace
        out = oiio.ImageOutput.create(str(tmp_path / "shot" / f"p.{f:04d}.exr"))
        out.open(str(tmp_path / "shot" / f"p.{f:04d}.exr"), spec)
        out.write_image(_recorded(truth, "arri_logc3", None, 0, 0, None))
        out.close()
    res = init_manifest(tmp_path / "shot", tmp_path / "capture.json", projection="latlong", fps=24)
    assert res.manifest["probe"]["encoding"] == "arri_logc3"
    assert any("probe.encoding arri_logc3" in n for n in res.notes)
    res.manifest["color_space"] = WS
    (tmp_path / "capture.json").write_text(json.dumps(res.manifest))
    img = load_probe_frame(load_capture(tmp_path / "capture.json"), 1)[0]
    assert np.abs(img / truth - 1.0).max() < 3e-4


def test_srgb_frames_in_a_display_space_are_decoded_once(tmp_path):
    from usdibl.capture.encodings import decode

    code = np.linspace(0.05, 1.0, 8 * 16 * 3, dtype=np.float32).reshape(8, 16, 3)
    path = _capture(tmp_path, [code], {"encoding": "srgb"})
    data = json.loads(path.read_text())
    data["color_space"] = "srgb_rec709_scene"
    path.write_text(json.dumps(data))
    img = load_probe_frame(load_capture(path), 0)[0]
    assert np.abs(img - decode(code, "srgb")).max() < 1e-6


def test_encoding_names_match_the_table_and_need_no_colour_science(tmp_path):
    import subprocess
    import sys

    from usdibl.capture.encodings import ENCODING_NAMES, _all

    assert ENCODING_NAMES == tuple(_all())
    path = _capture(tmp_path, [_truth()], {"encoding": "ARRI LogC3", "logc3_ei": 800})
    code = ("import sys; from usdibl.capture.manifest import load_capture; from usdibl.cli import build_parser; "
            f"build_parser(); c = load_capture({str(path)!r}); assert c.probe.encoding == 'arri_logc3'; "
            "print('colour' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.stdout.strip() == "False", out.stderr[-2000:]


def test_logc3_black_stored_as_float32_is_not_counted_as_negative(tmp_path):
    black = np.float32(encode(np.zeros(3), "arri_logc3")[0])          # 0.0928..., decodes to about -1.6e-10
    frame = np.full((8, 16, 3), black, np.float32)
    frame[0, 0] = np.float32(encode(np.full(3, -1e-3), "arri_logc3")[0])  # real sensor noise stays counted
    cap = load_capture(_capture(tmp_path, [frame], {"encoding": "arri_logc3"}))
    img, report, _ = load_probe_frame(cap, 0)
    assert report.negative == 3 and np.all(img == 0)
