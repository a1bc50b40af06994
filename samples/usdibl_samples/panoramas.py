"""The bundled real HDR panoramas (CC0, Poly Haven, by Greg Zaal): ground truth for tests and
for the benchmark's sweeps, shipped with usdibl_samples so that neither reads tests/ by path.

``samples/usdibl_samples/data/PANORAMAS.md`` describes them (scene, dynamic range, peak).
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["PANORAMAS", "panorama_dir", "panorama_path"]

#: The names of the bundled panoramas (``<name>.exr`` in :func:`panorama_dir`).
PANORAMAS = ("courtyard", "interior", "studio", "sunset")


def panorama_dir() -> Path:
    """The folder that holds the bundled panoramas."""
    return Path(__file__).resolve().parent / "data"


def panorama_path(name: str) -> Path:
    """The path of one bundled panorama, by name (``"sunset"``) or file name (``"sunset.exr"``)."""
    stem = name[:-4] if name.endswith(".exr") else name
    if stem not in PANORAMAS:
        raise KeyError(f"no bundled panorama {name!r}; known: {', '.join(PANORAMAS)}")
    return panorama_dir() / f"{stem}.exr"
