"""``python -m usdibl.cli ...``: the ``usdibl`` command."""
from __future__ import annotations

import sys

from .app import main

sys.exit(main())
