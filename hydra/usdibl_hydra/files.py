"""Output files of the consumer side: the mode an ordinary ``open()`` would give them.

``tempfile.mkstemp`` creates 0600 files; a render written that way cannot be read by the rest
of a farm. Writers chmod their temporary file to :func:`default_file_mode` before renaming it.
"""
from __future__ import annotations

import os

__all__ = ["default_file_mode"]


def default_file_mode() -> int:
    """0o666 less the process umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask
