"""The filter-default study: its scoring against analytic cases, and the default it decides."""
import numpy as np
import pytest

from usdibl.bench import filter_family as ff
from usdibl.temporal.filter import DEFAULT_FILTER, filter_kernel
from usdibl.temporal.pipeline import TemporalSettings


def test_filter_matrix_is_the_pipelines_window():
    m = ff.filter_matrix("gaussian", 5, 9)
    np.testing.assert_allclose(m.sum(axis=1), 1.0, rtol=1e-12)                 # edges renormalised
    np.testing.assert_allclose(m[4, 2:7], filter_kernel("gaussian", 5), rtol=1e-12)
    assert np.all(np.triu(ff.filter_matrix("gaussian-causal", 5, 9), 1) == 0)   # no future taps


def test_white_noise_error_is_sigma_over_root_taps():
    """Static truth, iid noise: a box of N taps leaves sigma^2 / N variance inside, sigma^2 / m
    at an edge output with m taps; the scored RMS must match that to sampling error."""
    sigma, n, count = 0.05, 96, 400
    rng = np.random.default_rng(0)
    signals = [{"class": "static", "sigma": sigma, "truth": np.ones(n),
                "observed": 1.0 + sigma * rng.standard_normal(n)} for _ in range(count)]
    errors = ff.score_family(signals, [("none", 1), ("box", 5)])
    taps = np.array([3, 4] + [5] * (n - 4) + [4, 3])
    expect = {("none", 1): sigma, ("box", 5): sigma * np.sqrt(np.mean(1.0 / taps))}
    for f, e in errors.items():
        assert np.sqrt(np.mean(np.square(e))) == pytest.approx(expect[f], rel=0.03)


def test_real_alternating_flicker_is_kept_only_without_filter():
    """No noise, a 1.0 / 1.4 alternation: none is exact; a symmetric kernel scales the
    alternation by its Nyquist response sum_k w_k (-1)^k inside the sequence."""
    n = 96
    truth = np.where(np.arange(n) % 2 == 0, 1.0, 1.4)
    errors = ff.score_family([{"class": "flicker", "sigma": 0.0, "truth": truth, "observed": truth}],
                             [("none", 1), ("gaussian", 5)])
    assert errors[("none", 1)][0] == 0.0
    w = filter_kernel("gaussian", 5)
    nyquist = float((w * (-1.0) ** np.arange(-2, 3)).sum())
    filtered = ff.filter_matrix("gaussian", 5, n) @ truth
    np.testing.assert_allclose(filtered[2:-2], 1.2 + 0.2 * nyquist * np.where(np.arange(2, n - 2) % 2, 1, -1),
                               rtol=1e-12)
    assert errors[("gaussian", 5)][0] > 0.05


def test_family_is_seeded_and_shared_evenly():
    a, b = ff.family_signals(50, seed=3), ff.family_signals(50, seed=3)
    assert all(np.array_equal(x["observed"], y["observed"]) for x, y in zip(a, b))
    assert {c: sum(s["class"] == c for s in a) for c in ff.CLASSES} == dict.fromkeys(ff.CLASSES, 10)
    assert not np.array_equal(a[0]["observed"], ff.family_signals(1, seed=4)[0]["observed"])


@pytest.mark.parametrize("seed", [ff.SEED, 1, 2])
def test_the_default_is_the_familys_choice_for_several_seeds(seed):
    r = ff.run_family(quick=True, seed=seed)
    assert tuple(r["choice"]) == DEFAULT_FILTER
    rows = {(x["kind"], x["width"]): x for x in r["rows"]}
    # the old default's worst case (real fast flicker smoothed) is far worse than the new one's
    assert rows[("gaussian", 5)]["worst"] > 1.5 * rows[DEFAULT_FILTER]["worst"]
    assert rows[("gaussian-causal", 3)]["lag_frames"] == pytest.approx(0.1192, abs=1e-4)


def test_settings_and_cli_default_are_that_filter():
    from usdibl.cli.app import build_parser

    s = TemporalSettings()
    assert (s.filter_kind, s.filter_width) == DEFAULT_FILTER
    args = build_parser().parse_args(["temporal", "cap.json", "-o", "out"])
    assert (args.filter, args.filter_width) == DEFAULT_FILTER
