"""The temporal filter's default, decided over a seeded family of lighting signals.

The temporal filter is linear and the same for every texel of a world-aligned panorama, and
irradiance on any normal is a linear functional of the panorama, so the irradiance of the
filtered dome is exactly the filter applied to the irradiance time series. The family is
therefore a family of irradiance signals ``truth(t)`` (what the renderer should reproduce) and
their measurements ``observed(t) = truth(t) (1 + sigma e_t)`` (e_t standard normal: exposure
jitter, sensor noise left after the irradiance average, bracket mismatch), one per seed draw:

- a class of real change, in equal shares (:data:`CLASSES`): ``static``; ``step`` (a light
  switched, x0.5..x2 at a random frame); ``flicker`` (square or sine, period 2..12 frames,
  amplitude 10..40%: fluorescent beats, a candle, a practical on a dimmer); ``ramp`` (x0.5..x2
  over the shot: clouds, sunset); ``motion`` (a smooth log-normal process, correlation 3..20
  frames: a probe carried through a set);
- a noise level sigma, in equal shares (:data:`NOISE_LEVELS`), and a random overall level.

Each filter (:data:`FILTERS`, the edge renormalisation of
:func:`usdibl.temporal.filter.window_weights` included) is scored per signal by its relative
RMS error against the truth over all frames; the distribution over the family (mean, median,
90th percentile, worst, and the mean regret: error over the best filter's on that signal) and
the winner per class and per noise level are reported. :func:`choose_default` takes the lowest
mean error; :data:`usdibl.temporal.filter.DEFAULT_FILTER` is that choice (tested).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from ..temporal.filter import DEFAULT_FILTER, filter_lag, window_weights
from .report import machine, write_report

__all__ = ["CLASSES", "NOISE_LEVELS", "FILTERS", "FRAMES", "SIGNALS", "SEED", "filter_matrix", "family_signals",
           "score_family", "choose_default", "bench_filter_family"]

log = logging.getLogger(__name__)

#: Classes of real lighting change, drawn in equal shares.
CLASSES = ("static", "step", "flicker", "ramp", "motion")
#: Relative per-frame measurement noise of the irradiance (sigma), drawn in equal shares: from a
#: locked-off, fixed-exposure HDR-video probe (0.3%) to a hand-held auto-exposed one (6%). An
#: assumed range, not a measurement: the winner per level is reported so a TD can pick by theirs.
NOISE_LEVELS = (0.003, 0.01, 0.03, 0.06)
#: Filters compared: none, the symmetric kinds at 3, 5 and 7 frames, and the causal ones at 3 and 5.
FILTERS = (("none", 1),
           *((k, w) for k in ("box", "triangle", "gaussian") for w in (3, 5, 7)),
           *((f"{k}-causal", w) for k in ("box", "triangle", "gaussian") for w in (3, 5)))
#: Frames per signal (about 4 s at 25 fps: long against every filter, short enough that edges count).
FRAMES = 96
#: Signals in the family (quick: a fifth).
SIGNALS = 1000
#: The family's seed in the bench (other seeds give the same winner: tests/bench).
SEED = 13


def filter_matrix(kind: str, width: int, n: int) -> np.ndarray:
    """(n, n) matrix of the filter over n frames (row i: output i's taps, edges renormalised)."""
    m = np.zeros((n, n))
    for i in range(n):
        for j, w in window_weights(kind, width, i, n).items():
            m[i, j] = w
    return m


def _truth(cls: str, n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n, dtype=np.float64)
    if cls == "step":
        return np.where(t >= rng.integers(n // 5, n - n // 5), np.exp(rng.uniform(np.log(0.5), np.log(2.0))), 1.0)
    if cls == "flicker":
        period, amp, phase = rng.choice([2, 3, 4, 6, 8, 12]), rng.uniform(0.1, 0.4), rng.uniform(0, 2 * np.pi)
        wave = np.sin(2 * np.pi * t / period + phase)
        shape = (wave >= 0).astype(np.float64) if rng.random() < 0.5 else 0.5 * (1 + wave)
        return 1.0 + amp * shape
    if cls == "ramp":
        return 1.0 + (np.exp(rng.uniform(np.log(0.5), np.log(2.0))) - 1.0) * t / (n - 1)
    if cls == "motion":
        length = rng.uniform(3.0, 20.0)
        x = rng.standard_normal(n + 240)
        y = np.convolve(x, np.exp(-0.5 * (np.arange(-60, 61) / length) ** 2), "same")[120:120 + n]
        return np.exp(0.2 * y / (y.std() + 1e-12))
    return np.ones(n)


def family_signals(count: int = SIGNALS, seed: int = SEED, n: int = FRAMES) -> list[dict]:
    """The seeded family: dicts of class, sigma, truth (n,) and observed (n,) (see the module notes)."""
    rng = np.random.default_rng(seed)
    out = []
    for s in range(count):
        cls, sigma = CLASSES[s % len(CLASSES)], NOISE_LEVELS[(s // len(CLASSES)) % len(NOISE_LEVELS)]
        truth = _truth(cls, n, rng) * np.exp(rng.uniform(-1.0, 1.0))
        out.append({"class": cls, "sigma": sigma, "truth": truth,
                    "observed": truth * (1.0 + sigma * rng.standard_normal(n))})
    return out


def score_family(signals: list[dict], filters=FILTERS) -> dict:
    """Per filter: its relative RMS error on every signal (list, family order)."""
    n = len(signals[0]["truth"])
    mats = {f: filter_matrix(*f, n) for f in filters}
    return {f: [float(np.sqrt(np.mean(((m @ s["observed"] - s["truth"]) / s["truth"]) ** 2))) for s in signals]
            for f, m in mats.items()}


def _winner(errors: dict, keep) -> str:
    means = {f: float(np.mean([e for e, k in zip(v, keep) if k])) for f, v in errors.items()}
    kind, width = min(means, key=means.get)
    return f"{kind} {width}"


def choose_default(errors: dict) -> tuple[str, int]:
    """The filter of lowest mean error over the family."""
    return min(errors, key=lambda f: float(np.mean(errors[f])))


def _rows(signals: list[dict], errors: dict) -> list[dict]:
    best = np.min(np.array(list(errors.values())), axis=0)
    rows = []
    for (kind, width), e in errors.items():
        e = np.asarray(e)
        rows.append({"kind": kind, "width": width, "lag_frames": round(filter_lag(kind, width), 9) + 0.0,
                     "mean": float(e.mean()), "median": float(np.median(e)), "p90": float(np.percentile(e, 90)),
                     "worst": float(e.max()), "mean_regret": float(np.mean(e / np.maximum(best, 1e-300))),
                     "by_class": {c: float(e[[s["class"] == c for s in signals]].mean()) for c in CLASSES}})
    return rows


def run_family(quick: bool = False, seed: int = SEED) -> dict:
    """The study: rows per filter, the winner per class and noise level, and the choice."""
    t0 = time.perf_counter()
    signals = family_signals(SIGNALS // 5 if quick else SIGNALS, seed)
    errors = score_family(signals)
    choice = choose_default(errors)
    return {"seed": seed, "signals": len(signals), "frames": FRAMES, "classes": list(CLASSES),
            "noise_levels": list(NOISE_LEVELS), "rows": _rows(signals, errors),
            "winner_by_class": {c: _winner(errors, [s["class"] == c for s in signals]) for c in CLASSES},
            "winner_by_noise": {str(x): _winner(errors, [s["sigma"] == x for s in signals]) for x in NOISE_LEVELS},
            "choice": list(choice), "default": list(DEFAULT_FILTER),
            "default_is_choice": tuple(choice) == tuple(DEFAULT_FILTER), "seconds": time.perf_counter() - t0}


def markdown(r: dict) -> list[str]:
    """The study as markdown lines (a section of the trade-off report, or its own page)."""
    lines = [f"{r['signals']} seeded irradiance signals (seed {r['seed']}) of {r['frames']} frames: real changes "
             f"({', '.join(r['classes'])}) in equal shares, measured with "
             f"{', '.join(f'{x:.1%}' for x in r['noise_levels'])}"
             " per-frame noise; error: relative RMS against the true signal over all frames (edges included); "
             "regret: error over the best filter's on the same signal; lag: the kernel's mean delay in frames "
             "(causal kinds only).\n",
             "| filter | width | lag | mean | median | p90 | worst | mean regret | " + " | ".join(r["classes"]) + " |",
             "|---|---|---|---|---|---|---|---|" + "---|" * len(r["classes"])]
    for x in sorted(r["rows"], key=lambda x: x["mean"]):
        lines.append(f"| {x['kind']} | {x['width']} | {x['lag_frames']:.2f} | {x['mean']:.4f} | {x['median']:.4f} | "
                     f"{x['p90']:.4f} | {x['worst']:.4f} | {x['mean_regret']:.2f} | "
                     + " | ".join(f"{x['by_class'][c]:.4f}" for c in r["classes"]) + " |")
    lines += ["", "Best filter per class: " + "; ".join(f"{c}: {w}" for c, w in r["winner_by_class"].items()) + ".",
              "", "Best filter per noise level: " + "; ".join(f"{float(s):.1%}: {w}" for s, w in
                                                               r["winner_by_noise"].items()) + ".",
              "", f"Lowest mean error: {' '.join(map(str, r['choice']))}; the default (usdibl.temporal.filter."
              f"DEFAULT_FILTER) is {' '.join(map(str, r['default']))}"
              f"{'' if r['default_is_choice'] else ' (NOT the choice: revisit)'}."]
    return lines


def bench_filter_family(out_dir: Path, quick: bool = False, seed: int = SEED) -> dict:
    """Run the study and write ``filter_family.json`` and ``filter_family.md`` into ``out_dir``."""
    r = {"machine": machine(), **run_family(quick, seed)}
    write_report(Path(out_dir), "filter_family", r,
                 "\n".join(["# The temporal filter's default, over a seeded family of signals\n",
                            "How the family is made and scored: usdibl/bench/filter_family.py (module notes).\n",
                            *markdown(r)]) + "\n")
    return r
