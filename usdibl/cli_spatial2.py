"""Old home of the ``spatial`` command: now :mod:`usdibl.cli.spatial`.

Kept only so that existing imports (``from usdibl.cli_spatial2 import main``) work; new code
imports :mod:`usdibl.cli.spatial`. To be removed once no test imports it.
"""
from __future__ import annotations

import sys

from .cli.spatial import add_parsers, main

__all__ = ["add_parsers", "main"]

if __name__ == "__main__":
    sys.exit(main())
