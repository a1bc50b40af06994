"""What every benchmark suite writes: the machine a figure was measured on, and the report files."""
from __future__ import annotations

import json
import os
import platform
from pathlib import Path

__all__ = ["machine", "write_report"]


def machine() -> dict:
    """The machine a figure was measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        mem = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem, "python": platform.python_version(),
            "system": platform.platform()}


def write_report(out_dir: Path, name: str, result: dict, markdown: str) -> None:
    """Write ``out_dir/name.json`` (the result) and ``out_dir/name.md`` (the markdown)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{name}.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    (out_dir / f"{name}.md").write_text(markdown)
