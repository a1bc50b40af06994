"""The light threshold chosen from the data (issue 12 part 2): scale-free, between walls and lights.

Synthetic radiance samples with a known answer: walls (log-normal luminance, 0.3 decade wide,
filling most of the sphere) and lights (a small solid angle at a contrast C over the walls' mode).
Any threshold strictly between the brightest wall sample and the dimmest light sample separates
them; the fixed rule (100 x the 90th percentile) does not for C < 100 and puts no seed at all on
the lights then.
"""
from __future__ import annotations

import numpy as np
import pytest

from usdibl.spatial.light_extraction.threshold import auto_threshold, choose_threshold
from usdibl.spatial.lights import LightSettings


def scene(contrast: float, wall: float = 1.0, light_share: float = 0.002, seed: int = 0, sky: float | None = None):
    """(luminance, solid angle) of 200 k samples: walls around ``wall``, lights at contrast x wall
    (uniform within 2x of it), an optional window of uniform sky at ``sky`` x wall (3 %)."""
    rng = np.random.default_rng(seed)
    n = 200_000
    n_l = int(light_share * n)
    y = wall * 10 ** rng.normal(0.0, 0.15, n)
    y[:n_l] = wall * contrast * rng.uniform(1.0, 2.0, n_l)
    if sky is not None:
        y[n_l:n_l + int(0.03 * n)] = wall * sky
    sa = np.full(n, 4 * np.pi / n)
    return y, sa, n_l


@pytest.mark.parametrize("contrast", [20.0, 100.0, 1e3, 1e4])
def test_auto_threshold_separates_walls_and_lights(contrast):
    y, sa, n_l = scene(contrast)
    tau, st = auto_threshold(y, sa)
    assert float(np.max(y[n_l:])) < tau < float(np.min(y[:n_l]))
    assert st["gap"] is not None
    # the fixed rule fails below 100x: no light voxel reaches it
    if contrast < 50:
        assert 100.0 * np.percentile(y, 90) > 2 * contrast


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e4])
def test_auto_threshold_is_scale_free(scale):
    y, sa, _ = scene(300.0)
    t1, _ = auto_threshold(y, sa)
    t2, _ = auto_threshold(y * scale, sa)
    assert t2 == pytest.approx(scale * t1, rel=1e-9)


def test_auto_threshold_with_a_bright_window_still_below_the_lamps():
    y, sa, n_l = scene(500.0, sky=20.0)
    tau, _ = auto_threshold(y, sa)
    assert tau < float(np.min(y[:n_l]))
    assert tau > float(np.max(y[n_l + int(0.03 * len(y)):]))   # above every wall sample


def test_auto_threshold_degenerate_inputs():
    assert auto_threshold(np.ones(10), np.ones(10))[0] == 0.0
    assert auto_threshold(np.zeros(10), np.ones(10))[0] == 0.0
    assert auto_threshold(np.array([np.nan, 1.0]), np.ones(2))[0] == 0.0


class _Samples:
    def __init__(self, y, sa):
        self.y, self.sa, self.valid = y, sa, np.ones(len(y), bool)


def test_choose_threshold_records_how():
    y, sa, _ = scene(50.0)
    yv = np.concatenate([np.full(1000, 0.5), np.full(10, 80.0)])
    tau, ch = choose_threshold(yv, LightSettings(), _Samples(y, sa))
    assert ch["method"].startswith("auto") and ch["value"] == tau and "otsu" in ch["statistics"]
    tau, ch = choose_threshold(yv, LightSettings(threshold=7.0), _Samples(y, sa))
    assert (tau, ch["method"]) == (7.0, "given")
    tau, ch = choose_threshold(yv, LightSettings(threshold_method="percentile"), None)
    assert ch["method"] == "percentile" and tau == pytest.approx(100 * np.percentile(yv, 90))
    assert LightSettings(threshold_factor=30.0).threshold_method == "percentile"
    tau, ch = choose_threshold(yv, LightSettings(), None)        # volume only: voxel luminances
    assert 0.5 < tau < 80.0 and ch["source"] == "voxel luminance"


def test_the_choice_in_words_and_on_the_lights():
    from dataclasses import replace

    from usdibl.spatial.light import AreaLight
    from usdibl.spatial.light_extraction.threshold import describe_choice
    from usdibl.spatial.lights import _annotated

    y, sa, _ = scene(50.0)
    tau, ch = choose_threshold(np.full(10, 0.5), LightSettings(), _Samples(y, sa))
    words = describe_choice(ch)
    assert words.startswith("auto") and f"{tau:.4g} nits" in words and "gap" in words
    assert "percentile" in describe_choice(choose_threshold(np.ones(5), LightSettings(threshold_method="percentile"))[1])
    ok = AreaLight(shape="disk", radius=0.1, radiance=np.ones(3), residuals={"disk": 0.02, "sphere": 0.2},
                   fit_residual=0.02, stats={"convergence": {"ratio": 0.9}})
    a = _annotated(ok, words)
    assert a.custom["threshold_provenance"] == words and "unsure" not in a.custom
    doubt = replace(ok, residuals={"disk": 0.02, "sphere": 0.03}, fit_residual=0.35,
                    stats={"convergence": {"ratio": 0.2}})
    b = _annotated(doubt, words)
    assert b.custom["unsure"] == ["light_or_bright_wall", "sphere_or_disk", "light_or_far_source"]
    assert "65%" in b.custom["unsure_reason"]
    # an unresolved light: its reason says what fixed its size (the rays' edges or the views' moments)
    small = replace(ok, stats={"convergence": {"ratio": 0.9}, "resolution_px": 2.8, "nearest_view_m": 2.3})
    assert "not fixed by the rays" in _annotated(small, words).custom["unsure_reason"]
    sized = _annotated(replace(small, flags=["moment-size"]), words).custom
    assert sized["unsure"] == ["unresolved"] and "image moments" in sized["unsure_reason"]
    assert "not fixed" not in sized["unsure_reason"]


def test_spatial_cli_threshold_and_seed_overrides():
    import argparse

    from usdibl.cli.spatial import _light_settings, add_parsers

    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers())
    args = parser.parse_args(["spatial", "cap", "-o", "out", "--threshold", "500nits", "--seed=-1.2,2.9,-0.6"])
    s = _light_settings(args)
    assert s.threshold == 500.0 and s.seeds == ((-1.2, 2.9, -0.6),) and args.max_distance is None
    s = _light_settings(parser.parse_args(["spatial", "cap", "-o", "out", "--threshold", "100"]))
    assert s.threshold_method == "percentile" and s.threshold_factor == 100.0 and s.threshold is None
    assert _light_settings(parser.parse_args(["spatial", "cap", "-o", "out"])).threshold_method == "auto"
