"""Old home of the ``focal`` and ``focal-surface`` commands: now :mod:`usdibl.cli.focal`.

Kept so that existing imports (``from usdibl.cli_spatial import focal_sweep, main``) work;
new code imports from :mod:`usdibl.cli.focal` and :mod:`usdibl.cli.args`.
"""
from __future__ import annotations

import sys

from .cli.args import add_light_encoding_argument, add_scheduler_arguments, parse_bounds, parse_threshold, parse_vec3
from .cli.focal import add_parsers, focal_sweep, main

__all__ = ["add_parsers", "parse_vec3", "parse_bounds", "parse_threshold", "focal_sweep", "main",
           "add_light_encoding_argument", "add_scheduler_arguments"]

if __name__ == "__main__":
    sys.exit(main())
