"""Argument types shared by every ``usdibl`` command (written once, used by all families).

Two kinds live here:

* ``argparse`` types (:func:`positive_int`, :func:`positive_float`, :func:`share`,
  :func:`open_unit`, :func:`int_range`, :func:`even_width`): a bad value makes argparse print one
  line naming the flag and exit with code 2 before any work starts;
* parsers of compound values that need the flag's name in their message (:func:`parse_vec3`,
  :func:`parse_bounds`, :func:`parse_threshold`): they raise
  :class:`usdibl.errors.SettingsError`, which the CLI prints as one line (exit code 2).

Also :func:`available_memory` and :func:`format_bytes`, for the commands that estimate the memory
a request needs and refuse it, with the estimate, before allocating anything.
"""
from __future__ import annotations

import argparse
import math
from typing import Callable

from ..errors import SettingsError
from ..resources import available_memory_bytes, usable_cpus

__all__ = ["positive_int", "non_negative_int", "positive_float", "share", "open_unit", "int_range", "even_width",
           "parse_vec3", "parse_bounds", "parse_threshold", "available_memory", "format_bytes", "memory_check",
           "cpu_count", "add_scheduler_arguments", "add_light_encoding_argument", "MEMORY_SHARE", "FALLBACK_MEMORY_BYTES"]

#: Share of the machine's available memory a single request may plan to use (dimensionless). The
#: focal kernel uses the same 80%: the rest is left to the interpreter, the OS and other processes.
MEMORY_SHARE = 0.8
#: Memory assumed where /proc/meminfo cannot be read (bytes): 4 GiB, a small laptop's free memory.
FALLBACK_MEMORY_BYTES = 4 << 30


def _number(text: str, kind: Callable[[str], float | int], what: str) -> float | int:
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    v = int(_number(text, int, "a whole number"))
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {v}")
    return v


def non_negative_int(text: str) -> int:
    """A whole number >= 0 (seeds)."""
    v = int(_number(text, int, "a whole number"))
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {v}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = float(_number(text, float, "a number"))
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def share(text: str) -> float:
    """A share in [0, 1)."""
    v = float(_number(text, float, "a number"))
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 1), got {text!r}")
    return v


def open_unit(text: str) -> float:
    """A number strictly between 0 and 1 (relative tolerances)."""
    v = float(_number(text, float, "a number"))
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return v


def int_range(lo: int, hi: int, why: str = "") -> Callable[[str], int]:
    """An argparse type: a whole number in ``lo .. hi`` inclusive (``why`` explains the bound)."""
    def parse(text: str) -> int:
        v = int(_number(text, int, "a whole number"))
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected a number in {lo}..{hi}{f' ({why})' if why else ''}, "
                                             f"got {v}")
        return v

    parse.__name__ = f"int in {lo}..{hi}"
    return parse


def even_width(lo: int, hi: int, why: str = "") -> Callable[[str], int]:
    """An argparse type: an even lat-long width in ``lo .. hi`` (the height is half of it)."""
    inner = int_range(lo, hi, why)

    def parse(text: str) -> int:
        v = inner(text)
        if v % 2:
            raise argparse.ArgumentTypeError(f"expected an even width (the height is width / 2), got {v}")
        return v

    parse.__name__ = f"even width in {lo}..{hi}"
    return parse


def parse_vec3(text: str, what: str = "value") -> tuple[float, float, float]:
    """``"X,Y,Z"`` -> three finite floats (:class:`SettingsError` naming ``what`` otherwise)."""
    parts = str(text).split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        v = tuple(float(p) for p in parts)
    except ValueError:
        raise SettingsError(f"{what} must be X,Y,Z (three numbers separated by commas), got {text!r}") from None
    if not all(math.isfinite(x) for x in v):
        raise SettingsError(f"{what} must be finite, got {text!r}")
    return v  # type: ignore[return-value]


def parse_bounds(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``"xmin,ymin,zmin,xmax,ymax,zmax"`` -> ((xmin, ymin, zmin), (xmax, ymax, zmax))."""
    parts = str(text).split(",")
    try:
        if len(parts) != 6:
            raise ValueError
        v = [float(p) for p in parts]
    except ValueError:
        raise SettingsError(f"--bounds must be xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}") from None
    lo, hi = tuple(v[:3]), tuple(v[3:])
    if not all(math.isfinite(x) for x in v) or any(b <= a for a, b in zip(lo, hi)):
        raise SettingsError(f"--bounds must be finite with max > min on every axis, got {text!r}")
    return lo, hi  # type: ignore[return-value]


def parse_threshold(text: str) -> tuple[str, float]:
    """``"F"`` (a factor on the luminance percentile) or ``"Lnits"`` (absolute, nits)."""
    t = str(text).strip().lower()
    kind = "absolute" if t.endswith("nits") else "factor"
    num = t[:-4] if kind == "absolute" else t
    try:
        v = float(num)
    except ValueError:
        raise SettingsError(f"--threshold must be a factor (e.g. 100) or a luminance in nits (e.g. 500nits), "
                            f"got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise SettingsError(f"--threshold must be > 0, got {text!r}")
    return kind, v


def available_memory() -> int:
    """Bytes one request may plan to use: :data:`MEMORY_SHARE` of the available memory."""
    return int(MEMORY_SHARE * available_memory_bytes())


def format_bytes(n: float) -> str:
    """``1536`` -> ``"1.5 KiB"`` (binary units, three significant figures)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover - the loop always returns


def memory_check(need: float, what: str, flag: str) -> None:
    """Raise :class:`SettingsError` when ``need`` bytes exceed :func:`available_memory`.

    The one line names the flag, the estimate and the limit, so the user can size the request.
    """
    limit = available_memory()
    if need > limit:
        raise SettingsError(f"{flag}: {what} needs about {format_bytes(need)}, more than the "
                            f"{format_bytes(limit)} this machine can spare ({MEMORY_SHARE:.0%} of its available "
                            "memory); refused before allocating")


def cpu_count() -> int:
    """CPUs this process may run on."""
    return usable_cpus()


def add_scheduler_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--frames-per-task`` of the stages that build a focal volume."""
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="build the focal volume on a Dask scheduler's workers as a reduction of partial volumes "
                        "(the capture on storage the workers see at the same paths); default in this process")
    p.add_argument("--frames-per-task", type=positive_int, default=None, metavar="N",
                   help="probe frames per focal-volume task with --scheduler; default about a million rays per "
                        "task (set by the capture, not the cluster: results do not depend on the workers)")


def add_light_encoding_argument(p: argparse.ArgumentParser) -> None:
    """``--light-encoding`` of the stages that write RectLights."""
    p.add_argument("--light-encoding", choices=["normalized", "radiance"], default="normalized",
                   help="RectLight textures: 'normalized' (default: unit-mean texture, mean radiance in intensity x "
                        "color, so consumers that drop the texture still get the mean) or 'radiance' (the texture "
                        "is the radiance, intensity 1, color 1)")
