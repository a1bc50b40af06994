"""The ``usdibl`` command line: one module per command family.

=======================  ==============================================================
module                   commands
=======================  ==============================================================
:mod:`.temporal`         ``temporal`` (probe video -> time-sampled dome), ``analyze``
:mod:`.focal`            ``focal`` (focal volume + lights), ``focal-surface``
:mod:`.spatial`          ``spatial`` (the whole spatial stage)
:mod:`.tools`            ``demo``, ``bench``, ``info``
``usdibl_hydra.cli``     ``render``, ``prt-bake`` (the reference renderer, if installed)
``usdibl_samples.cli``   ``samples`` (synthetic captures, if installed)
=======================  ==============================================================

Shared pieces: :mod:`.args` (argument types: positive numbers, ranges, vec3, bounds,
thresholds, memory estimates), :mod:`.outputs` (checks on output paths before any work) and
:mod:`.app` (the parser and the one mapping from exceptions to exit codes: a user error is one
line on stderr and exit 2, Ctrl-C exit 130, anything else a bug with its traceback).

A family module offers ``add_parsers(subparsers)`` and may declare ``USER_ERRORS``, the
exception types it raises for user errors besides :class:`usdibl.errors.UsdiblError`.
"""
from __future__ import annotations

from .app import build_parser, main, one_line, user_error_types

__all__ = ["build_parser", "main", "one_line", "user_error_types"]
