"""The ``usdibl`` program: the parser, the command families it registers, and the one mapping
from exceptions to exit codes.

Exit codes, decided by the exception's type (never its name):

* 0: done;
* 2: a user error: a bad flag (argparse), or a :class:`usdibl.errors.UsdiblError`, or one of the
  error bases the consumer packages declare in their CLI module's ``USER_ERRORS`` (the renderer's
  ``RenderError``, the samples' ``SampleError``). One line on stderr,
  ``usdibl COMMAND: error: MESSAGE``; messages that arrive in several lines (OpenImageIO, USD)
  are joined into one;
* 130: interrupted (Ctrl-C), one line;
* anything else is a bug and shows its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
from types import ModuleType
from typing import Any, Callable, NoReturn, Sequence

from .. import __version__
from ..errors import UsdiblError

__all__ = ["OneLineParser", "build_parser", "main", "run_standalone", "user_error_types", "one_line",
           "FAMILIES", "EXIT_USER_ERROR", "EXIT_INTERRUPTED"]

log = logging.getLogger("usdibl")

#: Exit code of every user error (argparse uses the same).
EXIT_USER_ERROR = 2
#: Exit code after Ctrl-C: 128 + SIGINT, what a shell reports for a process the signal ended.
EXIT_INTERRUPTED = 130

#: The command families, in the order ``usdibl --help`` lists them. The consumer packages
#: (renderer, samples) are optional: a family whose module is missing is left out.
FAMILIES = ("usdibl.cli.temporal", "usdibl.cli.focal", "usdibl.cli.spatial", "usdibl.cli.capture", "usdibl.cli.tools",
            "usdibl_hydra.cli", "usdibl_samples.cli")
_OPTIONAL = ("usdibl_hydra.cli", "usdibl_samples.cli")


def one_line(message: object) -> str:
    """A message in one line: line breaks (OpenImageIO's and USD's multi-line errors) become
    ``"; "``, blank lines and surrounding space are dropped."""
    lines = [ln.strip() for ln in str(message).splitlines()]
    return "; ".join(ln for ln in lines if ln) or type(message).__name__


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, ``PROG: error: MESSAGE`` (exit 2).

    argparse's own form prints the usage first (two or more lines); the usage stays one
    ``--help`` away. Sub-command parsers inherit this class.
    """

    def error(self, message: str) -> NoReturn:  # noqa: D102 - argparse's signature
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def _families() -> list[ModuleType]:
    mods = []
    for name in FAMILIES:
        try:
            mods.append(importlib.import_module(name))
        except ImportError as e:
            if name not in _OPTIONAL:
                raise
            log.debug("%s not available: %s", name, e)  # a consumer package that is not installed
    return mods


def user_error_types(modules: Sequence[ModuleType] | None = None) -> tuple[type[BaseException], ...]:
    """:class:`UsdiblError` and the ``USER_ERRORS`` each family module declares."""
    types: list[type[BaseException]] = [UsdiblError]
    for mod in _families() if modules is None else modules:
        types.extend(t for t in getattr(mod, "USER_ERRORS", ()) if t not in types)
    return tuple(types)


def build_parser(modules: Sequence[ModuleType] | None = None) -> argparse.ArgumentParser:
    """The ``usdibl`` parser with every installed command family (or those of ``modules``)."""
    parser = OneLineParser(prog="usdibl", description=(
        "Temporally and spatially varying image based lighting from HDR-video light probes, as OpenUSD layers."))
    parser.add_argument("--version", action="version", version=f"usdibl {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _families() if modules is None else modules:
        mod.add_parsers(sub)
    return parser


def _command_name(args: argparse.Namespace) -> str:
    name = str(getattr(args, "command", "") or "")
    extra = getattr(args, "samples_command", None) or getattr(args, "capture_command", None)
    return f"{name} {extra}" if extra else name


def run_parsed(args: argparse.Namespace, errors: tuple[type[BaseException], ...]) -> int:
    """Run ``args.func(args)`` and map what it raises to an exit code (see the module notes)."""
    name = _command_name(args)
    try:
        return int(args.func(args) or 0)
    except errors as e:
        print(f"usdibl {name}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"usdibl {name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _configure_logging(verbose: int) -> None:
    """Log records at WARNING and above (INFO with -v, DEBUG with -vv); Python warnings (numpy's
    RuntimeWarnings and the like) become records of the ``py.warnings`` logger, shown only with
    -v, so stderr holds nothing but usdibl's own lines and the one error line."""
    logging.basicConfig(level=logging.WARNING - 10 * min(int(verbose or 0), 2),
                        format="%(levelname)s %(name)s: %(message)s")
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.NOTSET if verbose else logging.ERROR)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``usdibl`` console script."""
    modules = _families()
    parser = build_parser(modules)
    args = parser.parse_args(argv)
    _configure_logging(args.verbose)
    return run_parsed(args, user_error_types(modules))


def run_standalone(add_parsers: Callable[[Any], None], argv: Sequence[str] | None,
                   errors: tuple[type[BaseException], ...] = (UsdiblError,)) -> int:
    """A one-family program (``python -m usdibl.cli.focal ...``) with the same error mapping."""
    parser = OneLineParser(prog="usdibl")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    add_parsers(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    args = parser.parse_args(argv)
    _configure_logging(args.verbose)
    return run_parsed(args, errors)
