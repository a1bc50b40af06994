"""Atomic file output (moved to :mod:`usdibl.io.staging`; these names stay importable here)."""
from __future__ import annotations

from .io.staging import atomic_output, default_file_mode

__all__ = ["atomic_output", "default_file_mode"]
