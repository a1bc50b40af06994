"""Bracket merges against brackets rendered from a real panorama with a known response."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.capture.brackets import CLIP_LEVEL, bracket_exposure, merge_brackets, merge_files
from usdibl.capture.encodings import encode
from usdibl.errors import FrameError, SettingsError

EXPOSURES = [1 / 256, 1 / 32, 1 / 4, 2, 16]


def _brackets(lin: np.ndarray, exposures, response="srgb") -> list[np.ndarray]:
    """8-bit brackets: linear x exposure, clipped at 1, encoded, quantised to 255 codes."""
    return [np.round(np.clip(encode(np.clip(lin * e, 0, 1), response), 0, 1) * 255) / 255 for e in exposures]


def _valid(lin, exposures):
    return ~np.any(lin * exposures[0] >= CLIP_LEVEL, axis=2) & np.all(lin * exposures[-1] > 2 / 255, axis=2)


def test_merge_recovers_radiance(courtyard_small):
    lin = np.asarray(courtyard_small, dtype=np.float64)
    res = merge_brackets(_brackets(lin, EXPOSURES), EXPOSURES, "srgb")
    ok = _valid(lin, EXPOSURES)
    rel = np.abs(res.radiance[ok] - lin[ok]) / lin[ok]
    # measured: median 0.37 %, 95th percentile 1.0 % (8-bit quantisation)
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.03
    assert res.clipped_fraction == 0.0 and res.ghost_fraction < 0.001 and res.ghost_median < 0.02


def test_clipped_fraction_is_the_truth(courtyard_small):
    lin = np.asarray(courtyard_small, dtype=np.float64)
    exps = EXPOSURES[2:]                      # shortest 1/4 s: the sky clips
    res = merge_brackets(_brackets(lin, exps)[::-1], exps[::-1], "srgb")   # any order
    truth = np.mean(np.any(np.round(np.clip(encode(np.clip(lin * exps[0], 0, 1), "srgb"), 0, 1) * 255) / 255
                           >= CLIP_LEVEL, axis=2))
    assert truth > 0.01
    assert res.clipped_fraction == pytest.approx(truth, abs=1e-12)
    assert res.exposures == tuple(exps)
    ok = _valid(lin, exps)
    assert np.median(np.abs(res.radiance[ok] - lin[ok]) / lin[ok]) < 0.01


def test_wrong_response_and_ghosts_show_in_the_figures(courtyard_small):
    lin = np.asarray(courtyard_small, dtype=np.float64)
    brackets = _brackets(lin, EXPOSURES)
    wrong = merge_brackets(brackets, EXPOSURES, "linear")
    assert wrong.ghost_median > 0.5          # the brackets disagree: response or exposures are wrong
    moved = [b.copy() for b in brackets]
    moved[2] = np.roll(moved[2], 9, axis=1)  # the camera moved in the middle bracket
    ghost = merge_brackets(moved, EXPOSURES, "srgb")
    assert ghost.ghost_fraction > 0.05 and ghost.ghost_map.any()


def test_recovered_response(courtyard_small):
    lin = np.asarray(courtyard_small, dtype=np.float64)[::2, ::2]
    res = merge_brackets(_brackets(lin, EXPOSURES), EXPOSURES, "recover")
    ok = _valid(lin, EXPOSURES)
    rel = np.abs(res.radiance[ok] - lin[ok]) / lin[ok]
    assert np.median(rel) < 0.03             # measured 0.8 % at full size


def test_exposures_from_exif(tmp_path, courtyard_small):
    import OpenImageIO as oiio

    lin = np.asarray(courtyard_small, dtype=np.float64)[:64, :128]
    times = [1 / 250, 1 / 30, 1 / 4]
    paths = []
    for i, (t, b) in enumerate(zip(times, _brackets(lin, [t * 8 for t in times]))):
        buf = oiio.ImageBuf(np.ascontiguousarray((b * 255).round().astype(np.uint8)))
        buf.specmod().attribute("ExposureTime", float(t))
        buf.specmod().attribute("FNumber", 8.0)
        p = tmp_path / f"b{i}.tif"
        assert buf.write(str(p))
        paths.append(p)
    res = merge_files(paths, response="srgb")
    # relative exposure t (ISO / 100) / N^2 = t / 64 (OpenImageIO's TIFF keeps no ISO: 100 assumed),
    # and the scene was exposed at 8 t
    assert np.allclose(res.exposures, [t / 64 for t in times], rtol=1e-5)
    ok = _valid(lin, [t * 8 for t in times])
    est = res.radiance[ok] / 64 / 8
    assert np.median(np.abs(est - lin[ok]) / lin[ok]) < 0.01


def test_bracket_exposure():
    assert bracket_exposure(1 / 100, 4.0, 400) == pytest.approx(1 / 100 * 4 / 16)
    assert bracket_exposure(0.5) == 0.5
    with pytest.raises(FrameError, match="no exposure time"):
        bracket_exposure(None)


def test_refusals():
    img = np.zeros((4, 4, 3))
    with pytest.raises(SettingsError, match="same exposure"):
        merge_brackets([img, img], [1.0, 1.0])
    with pytest.raises(SettingsError, match="2 brackets but 1 exposures"):
        merge_brackets([img, img], [1.0])
    with pytest.raises(SettingsError, match="unknown encoding"):
        merge_brackets([img, img], [1.0, 2.0], "nonsense")
