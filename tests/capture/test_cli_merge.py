"""``usdibl capture merge``: brackets rendered from a real panorama (the courtyard, 256 x 128)
with a known response, merged through the CLI; the EXR it writes against the panorama."""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.capture.brackets import CLIP_LEVEL
from usdibl.capture.encodings import encode
from usdibl.cli.app import JSON_KEYS, main

#: exposure times (s) at f/8: relative exposures t / 64 (OpenImageIO's TIFF keeps no ISO: 100)
TIMES = (1 / 125, 1 / 30, 1 / 8, 1 / 2, 2)
#: the scene is exposed at SCENE_GAIN x t: the sun clips in the shortest bracket (0.7 % of the
#: pixels) and the darkest shade is above 2 codes in the longest
SCENE_GAIN = 8.0


def _write_brackets(folder, lin, times, response="srgb", exif=True):
    import OpenImageIO as oiio

    paths = []
    for i, t in enumerate(times):
        v = np.clip(lin * t * SCENE_GAIN, 0, 1)
        v = v ** (1 / 2.2) if response == "gamma 2.2" else encode(v, response)
        code = np.round(np.clip(v, 0, 1) * 255).astype(np.uint8)
        buf = oiio.ImageBuf(np.ascontiguousarray(code))
        if exif:
            buf.specmod().attribute("ExposureTime", float(t))
            buf.specmod().attribute("FNumber", 8.0)
        p = folder / f"bracket_{i}.{'tif' if exif else 'png'}"
        assert buf.write(str(p)), buf.geterror()
        paths.append(p)
    return paths


def _read_exr(path):
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    assert buf.spec().format == oiio.FLOAT  # float32, never half
    return np.asarray(buf.get_pixels(oiio.FLOAT)).reshape(buf.spec().height, buf.spec().width, -1)


def _valid(lin, times):
    """Pixels no bracket can only bound: unclipped in the shortest, above 2 codes in the longest."""
    return (~np.any(lin * times[0] * SCENE_GAIN >= CLIP_LEVEL, axis=2)
            & np.all(lin * times[-1] * SCENE_GAIN > 2 / 255, axis=2))


def test_merge_from_exif_matches_the_panorama(tmp_path, courtyard_small, capsys):
    lin = np.asarray(courtyard_small, dtype=np.float64)
    paths = _write_brackets(tmp_path, lin, TIMES)
    out = tmp_path / "merged.exr"
    assert main(["capture", "merge", *map(str, paths[::-1]), "-o", str(out), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert tuple(obj) == JSON_KEYS and obj["ok"] and obj["error"] is None
    s = obj["summary"]
    assert s["output"] == str(out.absolute()) and out.is_file()
    assert s["exposures_from"] == "metadata" and s["response"] == "srgb" and s["non_finite"] == 0
    assert np.allclose(s["exposures"], [t / 64 for t in TIMES], rtol=1e-5)
    assert (s["width"], s["height"]) == (256, 128)
    # the truth's clipped fraction: pixels with a channel at code 255 in the shortest bracket (the sun)
    code = np.round(np.clip(encode(np.clip(lin * TIMES[0] * SCENE_GAIN, 0, 1), "srgb"), 0, 1) * 255)
    truth_clip = float(np.mean(np.any(code >= 255, axis=2)))
    assert truth_clip > 0.005
    assert s["clipped_fraction"] == pytest.approx(truth_clip, abs=1e-6)
    assert s["ghost_fraction"] < 0.001 and s["ghost_median"] < 0.02   # a still scene: brackets agree
    rad = _read_exr(out)
    ok = _valid(lin, TIMES)
    assert ok.mean() > 0.9
    rel = np.abs(rad[ok] / (64 * SCENE_GAIN) - lin[ok]) / lin[ok]
    # measured: median 0.29 %, 95th percentile 0.79 %, max 2.5 % (8-bit quantisation)
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.03


def test_given_exposures_and_a_gamma_response(tmp_path, courtyard_small, capsys):
    lin = np.asarray(courtyard_small, dtype=np.float64)[:64, :128]
    paths = _write_brackets(tmp_path, lin, TIMES, response="gamma 2.2", exif=False)
    out = tmp_path / "merged.exr"
    exps = ",".join(f"1/{round(1 / t)}" if t < 1 else f"{t:g}" for t in TIMES)
    assert main(["capture", "merge", *map(str, paths), "-o", str(out), "--exposures", exps,
                 "--response", "gamma 2.2"]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "gamma 2.2 response" in text and "clipped" in text
    rad = _read_exr(out)
    ok = _valid(lin, TIMES)
    rel = np.abs(rad[ok] / SCENE_GAIN - lin[ok]) / lin[ok]
    assert np.median(rel) < 0.01            # measured 0.35 % (95th percentile 0.96 %)
    # the wrong response shows in the figures (brackets disagree), the file is still written
    assert main(["capture", "merge", *map(str, paths), "-o", str(out), "--exposures", exps, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"]["ghost_median"] > 0.05


def test_refusals(tmp_path, courtyard_small, capsys):
    paths = _write_brackets(tmp_path, np.asarray(courtyard_small)[:16, :32], TIMES[:2], exif=False)
    argv = ["capture", "merge", *map(str, paths)]
    assert main([*argv, "-o", str(tmp_path / "m.exr")]) == 2          # no EXIF, no --exposures
    assert "no EXIF exposure time" in capsys.readouterr().err
    assert main([*argv, "-o", str(tmp_path / "m.exr"), "--exposures", "1/100"]) == 2
    assert "1 values for 2 brackets" in capsys.readouterr().err
    assert main([*argv, "-o", str(tmp_path / "m.png"), "--exposures", "1,2"]) == 2
    assert "must end in .exr" in capsys.readouterr().err
    assert main([*argv, "-o", str(paths[0].with_suffix(".exr")), "--exposures", "1,1"]) == 2
    assert "same exposure" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.exr"))


def test_camera_raw_brackets(tmp_path, capsys):
    """DNG brackets (the synthetic sensor of test_raw.py: 14-bit-like levels, RGGB, as-shot white
    balance) through the CLI: linear response and exposures from the raw metadata."""
    pytest.importorskip("rawpy")
    from test_raw import write_dng   # tests/capture is on sys.path (pytest's rootdir-less import mode)

    yy, xx = np.mgrid[0:48, 0:64] / 48.0
    scene = np.stack([0.1 + 0.4 * xx, 0.2 + 0.3 * yy, 0.05 + 0.2 * (xx + yy)], axis=-1)
    scene *= np.exp(np.linspace(np.log(0.1), 0.0, 64))[None, :, None]
    scene *= 300.0 / scene.max()                         # 2.2 .. 300 relative to the white level at 1 s
    paths = []
    for i, t in enumerate((1 / 400, 1 / 100, 1 / 25)):
        paths.append(tmp_path / f"b{i}.dng")
        write_dng(paths[-1], scene * t, exposure_time=t)
    out = tmp_path / "raw.exr"
    assert main(["capture", "merge", *map(str, paths), "-o", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["response"] == "linear" and s["exposures_from"] == "metadata"
    assert np.allclose(s["exposures"], [1 / 400, 1 / 100, 1 / 25], rtol=1e-6)
    inner = (slice(4, -4), slice(4, -4))                  # AHD's border rows
    rel = np.abs(_read_exr(out)[inner] / scene[inner] - 1.0)
    # measured: mean 2.9e-4, median 1.1e-4, worst 2.6e-3 (48 x 64, three brackets 2 stops apart)
    assert rel.mean() < 1e-3 and rel.max() < 5e-3, (rel.mean(), rel.max())
    # a raw response other than linear is refused before anything is written
    assert main(["capture", "merge", *map(str, paths), "-o", str(tmp_path / "x.exr"), "--response", "srgb"]) == 2
    assert "its response is 'linear'" in capsys.readouterr().err and not (tmp_path / "x.exr").exists()


def test_recovered_response(tmp_path, courtyard_small, capsys):
    lin = np.asarray(courtyard_small, dtype=np.float64)[::2, ::2]
    paths = _write_brackets(tmp_path, lin, TIMES)
    out = tmp_path / "merged.exr"
    assert main(["capture", "merge", *map(str, paths), "-o", str(out), "--response", "recover", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["response"].startswith("recovered")
    ok = _valid(lin, TIMES)
    rel = np.abs(_read_exr(out)[ok] / (64 * SCENE_GAIN) - lin[ok]) / lin[ok]
    assert np.median(rel) < 0.03, np.median(rel)      # measured 0.59 % (95th percentile 1.4 %) at 128 x 64
