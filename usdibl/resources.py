"""What this machine offers a run: usable CPUs and available memory.

One place for the figures that sizing decisions (worker counts, memory budgets and refusals
with an estimate) and the benchmarks' machine descriptions read.
"""
from __future__ import annotations

import os

__all__ = ["available_memory_bytes", "usable_cpus", "FALLBACK_AVAILABLE_BYTES"]

#: what :func:`available_memory_bytes` assumes where /proc/meminfo cannot be read (8 GiB: a
#: modest workstation, so a refusal errs on the safe side)
FALLBACK_AVAILABLE_BYTES = 8 << 30


def available_memory_bytes() -> int:
    """MemAvailable of /proc/meminfo in bytes (Linux), else :data:`FALLBACK_AVAILABLE_BYTES`."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return FALLBACK_AVAILABLE_BYTES


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)
