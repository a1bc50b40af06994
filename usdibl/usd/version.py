"""The USD release this process runs (for ``usdibl info``; only usdibl/usd imports pxr)."""
from __future__ import annotations

__all__ = ["usd_version"]


def usd_version() -> str:
    """``"26.11"`` for ``pxr.Usd.GetVersion() == (0, 26, 11)`` (Pixar's release name)."""
    from pxr import Usd

    major, minor, patch = Usd.GetVersion()
    return f"{minor}.{patch:02d}" if major == 0 else f"{major}.{minor}.{patch}"
