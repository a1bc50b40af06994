"""Camera encodings: decoding log-encoded frames of a known linear frame, round trips, exposure."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.capture import encodings as enc
from usdibl.errors import SettingsError

LOG_CURVES = ["arri_logc3", "arri_logc4", "sony_slog3", "red_log3g10", "canon_log", "canon_log2", "canon_log3",
              "pq", "hlg", "srgb"]


def _known_linear(courtyard_small: np.ndarray, name: str) -> np.ndarray:
    """The courtyard scaled into the encoding's range (0.1 % of its top to its top)."""
    lo, hi = enc.encoding(name).linear_range
    lin = np.asarray(courtyard_small, dtype=np.float64)
    lin = lin / lin.max() * hi
    return np.clip(lin, hi * 1e-3, hi)


@pytest.mark.parametrize("name", LOG_CURVES)
def test_decode_of_encoded_frame_matches_the_linear_frame(courtyard_small, name):
    lin = _known_linear(courtyard_small, name)
    coded = enc.encode(lin, name).astype(np.float32)   # a float32 EXR's worth of precision
    assert 0.0 <= coded.min() and coded.max() <= 1.0 + 1e-6
    back = enc.decode(coded, name, working_space=None)
    rel = np.abs(back - lin) / lin
    assert rel.max() < 1e-4, (name, rel.max())


@pytest.mark.parametrize("name", LOG_CURVES)
def test_round_trip_through_colour_science_encode(name):
    codes = np.linspace(0.05, 0.95, 37)
    again = enc.encode(enc.decode(codes, name, working_space=None).astype(np.float64), name)
    assert np.max(np.abs(again - codes)) < 1e-5


def test_reference_points():
    # 18 % grey: LogC3 EI 800 code 0.391 (ARRI), S-Log3 0.4106 (Sony: 420/1023), Log3G10 v3 1/3 (RED)
    assert enc.encode(np.array(0.18), "arri_logc3") == pytest.approx(0.3910, abs=2e-4)
    assert enc.encode(np.array(0.18), "sony_slog3") == pytest.approx(420 / 1023, abs=2e-4)
    assert enc.encode(np.array(0.18), "red_log3g10") == pytest.approx(1 / 3, abs=1e-4)
    assert enc.decode(np.array(1.0), "pq", working_space=None) == pytest.approx(10000.0, rel=1e-6)


def test_camera_gamut_to_working_space():
    grey = enc.encode(np.full((1, 3), 0.18), "arri_logc3")
    out = enc.decode(grey, "ARRI LogC3", working_space="lin_rec709_scene")
    assert np.allclose(out, 0.18, rtol=1e-4)  # a neutral stays neutral (both white points D65)
    red = enc.decode(enc.encode(np.array([[0.5, 0.1, 0.1]]), "arri_logc3"), "arri_logc3")
    cam = enc.decode(enc.encode(np.array([[0.5, 0.1, 0.1]]), "arri_logc3"), "arri_logc3", working_space=None)
    assert red[0, 0] > cam[0, 0] * 1.1  # AWG3 red is more saturated than Rec.709's


def test_names_and_aliases():
    assert enc.encoding("S-Log3").name == "sony_slog3"
    assert enc.encoding("ARRI LogC4").name == "arri_logc4"
    assert enc.encoding("ST 2084").name == "pq"
    with pytest.raises(SettingsError, match="unknown encoding 'vlog2'"):
        enc.encoding("vlog2")


def test_exposure_normalisation():
    img = np.full((2, 2, 3), 0.25, np.float32)
    assert np.allclose(enc.normalise_exposure(img, ev_offset=2.0), 1.0)
    assert np.allclose(enc.normalise_exposure(img, nd_stops=enc.nd_density_to_stops(0.9)), 0.25 * 10 ** 0.9,
                       rtol=1e-6)
    wb = enc.normalise_exposure(img, ev_offset=1.0, white_balance=(2.0, 1.0, 0.5))
    assert np.allclose(wb[0, 0], [1.0, 0.5, 0.25])
    for bad in ({"ev_offset": 40.0}, {"nd_stops": -1.0}, {"ev_offset": float("nan")}):
        with pytest.raises(SettingsError):
            enc.normalise_exposure(img, **bad)
    with pytest.raises(SettingsError):
        enc.normalise_exposure(img, white_balance=(1.0, 0.0, 1.0))
