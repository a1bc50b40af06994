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

The observability contract, the same for every command (:func:`add_common_flags`):

* ``-v`` / ``-vv`` (more logging), ``-q`` (errors only, no progress) and ``--json`` are accepted
  before the command and after it (``usdibl -v temporal ...`` = ``usdibl temporal ... -v``);
* progress goes to stderr (:mod:`usdibl.progress`: a bar on a terminal, a line per step in a
  log), never to stdout;
* ``--json``: stdout holds one JSON object and nothing else (:data:`JSON_KEYS`). A command with
  its own ``--json`` (``analyze``, ``capture init``, ``info``) prints its own object; for every
  other one the summary lines it would print are collected and wrapped, with the command's
  structured summary where it sets ``args.json_summary``. Errors still go to stderr as one line
  and the object says ``"ok": false`` with the message;
* ``usdibl --version``, and ``usdibl info`` for the versions of everything underneath.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import logging
import sys
import time
from types import ModuleType
from typing import Any, Callable, NoReturn, Sequence

from .. import __version__
from ..errors import UsdiblError

__all__ = ["OneLineParser", "build_parser", "main", "run_standalone", "user_error_types", "one_line",
           "add_common_flags", "FAMILIES", "EXIT_USER_ERROR", "EXIT_INTERRUPTED", "JSON_KEYS"]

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
#: Which family module registers each command, so ``usdibl COMMAND ...`` imports that module only
#: (all of them for ``--help`` or an unknown name): importing every family costs ~0.6 s of every
#: start-up (usdibl_samples pulls scipy). tests/test_cli_observability.py checks it against the parsers.
COMMANDS = {"temporal": "usdibl.cli.temporal", "analyze": "usdibl.cli.temporal", "focal": "usdibl.cli.focal",
            "focal-surface": "usdibl.cli.focal", "spatial": "usdibl.cli.spatial", "capture": "usdibl.cli.capture",
            "demo": "usdibl.cli.tools", "bench": "usdibl.cli.tools", "info": "usdibl.cli.tools",
            "preview": "usdibl.cli.tools", "render": "usdibl_hydra.cli", "prt-bake": "usdibl_hydra.cli",
            "samples": "usdibl_samples.cli"}
#: The keys of the object ``--json`` prints for a command without its own JSON form:
#: ``command`` (e.g. "temporal", "capture check"), ``ok`` (exit code 0), ``exit_code``,
#: ``seconds`` (wall time of the command), ``summary`` (the command's structured summary, or the
#: JSON it printed, or null), ``messages`` (the summary lines it would have printed) and
#: ``error`` (the one-line message of a user error, or null).
JSON_KEYS = ("command", "ok", "exit_code", "seconds", "summary", "messages", "error")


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


def _command_families(argv: Sequence[str] | None) -> list[ModuleType]:
    """The family module of ``argv``'s command alone when it is known and installed, else all."""
    args = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in args if not a.startswith("-")), None)
    name = COMMANDS.get(first or "")
    if name is not None and "-h" not in args[:args.index(first)] and "--help" not in args[:args.index(first)]:
        try:
            return [importlib.import_module(name)]
        except ImportError as e:
            if name not in _OPTIONAL:
                raise
            log.debug("%s not available: %s", name, e)
    return _families()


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
    _add_top_flags(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _families() if modules is None else modules:
        mod.add_parsers(sub)
    add_common_flags(parser)
    return parser


def _add_top_flags(parser: argparse.ArgumentParser) -> None:
    """``-v``, ``-q`` and ``--json`` before the command (their own dests, merged after parsing:
    a sub-command's defaults would otherwise overwrite what was given before it)."""
    parser.add_argument("-v", "--verbose", dest="top_verbose", action="count", default=0,
                        help="more logging (-vv for debug); also accepted after the command")
    parser.add_argument("-q", "--quiet", dest="top_quiet", action="store_true",
                        help="errors only, no progress; also accepted after the command")
    parser.add_argument("--json", dest="top_json", action="store_true",
                        help="print the command's summary as one JSON object on stdout (nothing else there)")


def _subcommand_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every parser below ``parser`` that runs a command (the leaves of the sub-command tree)."""
    found: list[argparse.ArgumentParser] = []
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]  # noqa: SLF001
    for action in subs:
        for child in dict.fromkeys(action.choices.values()):  # aliases map to the same parser
            inner = _subcommand_parsers(child)
            found.extend(inner or [child])
    return found


def add_common_flags(parser: argparse.ArgumentParser) -> None:
    """Give every sub-command of ``parser`` ``-v``, ``-q`` and ``--json`` where it has none.

    A flag a command defines itself is kept (``temporal -q``, ``samples make --quiet``,
    ``analyze --json``); the added ones default to "not given" (argparse.SUPPRESS), so the value
    given before the command survives. A command whose ``--json`` is added here is marked
    ``json_wrapped``: :func:`main` prints its object for it.
    """
    for p in _subcommand_parsers(parser):
        taken = p._option_string_actions  # noqa: SLF001 - argparse has no public lookup
        free = [o for o in ("-v", "--verbose") if o not in taken]
        if free:
            p.add_argument(*free, dest="verbose", action="count", default=argparse.SUPPRESS,
                           help="more logging (-vv for debug)")
        free = [o for o in ("-q", "--quiet") if o not in taken]
        if free:
            dest = taken["--quiet"].dest if "--quiet" in taken else taken["-q"].dest if "-q" in taken else "quiet"
            p.add_argument(*free, dest=dest, action="store_true", default=argparse.SUPPRESS,
                           help="errors only, no progress")
        if "--json" not in taken:
            p.add_argument("--json", dest="json", action="store_true", default=argparse.SUPPRESS,
                           help="print the summary as one JSON object on stdout (usdibl.cli.app.JSON_KEYS)")
            p.set_defaults(json_wrapped=True)


def merge_common_flags(args: argparse.Namespace) -> argparse.Namespace:
    """``args.verbose``, ``args.quiet`` and ``args.json`` from the flags given before and after
    the command (counts add, switches or)."""
    args.verbose = int(getattr(args, "top_verbose", 0) or 0) + int(getattr(args, "verbose", 0) or 0)
    args.quiet = bool(getattr(args, "top_quiet", False) or getattr(args, "quiet", False))
    args.json = bool(getattr(args, "top_json", False) or getattr(args, "json", False))
    return args


def _command_name(args: argparse.Namespace) -> str:
    name = str(getattr(args, "command", "") or "")
    extra = getattr(args, "samples_command", None) or getattr(args, "capture_command", None)
    return f"{name} {extra}" if extra else name


def _run_command(args: argparse.Namespace, errors: tuple[type[BaseException], ...]) -> tuple[int, str | None]:
    """``args.func(args)``: its exit code and, for a user error, the one-line message."""
    try:
        return int(args.func(args) or 0), None
    except errors as e:
        return EXIT_USER_ERROR, one_line(e)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED, "interrupted"


def run_parsed(args: argparse.Namespace, errors: tuple[type[BaseException], ...]) -> int:
    """Run ``args.func(args)`` and map what it raises to an exit code (see the module notes).

    With ``--json`` on a command marked ``json_wrapped`` what it prints is collected and printed
    as one JSON object (:data:`JSON_KEYS`)."""
    name = _command_name(args)
    if not (getattr(args, "json", False) and getattr(args, "json_wrapped", False)):
        rc, message = _run_command(args, errors)
        _report_error(name, rc, message)
        return rc
    buffer = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buffer):
        rc, message = _run_command(args, errors)
    _report_error(name, rc, message)
    printed = buffer.getvalue()
    summary = getattr(args, "json_summary", None)
    if summary is None:
        with contextlib.suppress(ValueError):
            summary = json.loads(printed) if printed.strip() else None
    from .temporal import jsonable

    out = {"command": name, "ok": rc == 0, "exit_code": rc, "seconds": round(time.perf_counter() - t0, 3),
           "summary": jsonable(summary), "messages": [ln for ln in printed.splitlines() if ln.strip()],
           "error": message if rc else None}
    print(json.dumps(out, default=str, allow_nan=False))
    return rc


def _report_error(name: str, rc: int, message: str | None) -> None:
    if message is None:
        return
    if rc == EXIT_INTERRUPTED:
        print(f"usdibl {name}: interrupted", file=sys.stderr)
    else:
        print(f"usdibl {name}: error: {message}", file=sys.stderr)


def _configure_logging(verbose: int, quiet: bool = False) -> None:
    """Log records at WARNING and above (INFO with -v, DEBUG with -vv, ERROR only with -q);
    Python warnings (numpy's RuntimeWarnings and the like) become records of the ``py.warnings``
    logger, shown only with -v, so stderr holds nothing but usdibl's own lines and the one error
    line. ``-q`` also turns progress off (:func:`usdibl.progress.configure`)."""
    from ..progress import configure

    level = logging.ERROR if quiet and not verbose else logging.WARNING - 10 * min(int(verbose or 0), 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.NOTSET if verbose else logging.ERROR)
    configure(quiet=quiet)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``usdibl`` console script."""
    modules = _command_families(argv)
    parser = build_parser(modules)
    args = merge_common_flags(parser.parse_args(argv))
    _configure_logging(args.verbose, args.quiet)
    try:
        return run_parsed(args, user_error_types(modules))
    finally:
        _quiet_off()


def run_standalone(add_parsers: Callable[[Any], None], argv: Sequence[str] | None,
                   errors: tuple[type[BaseException], ...] = (UsdiblError,)) -> int:
    """A one-family program (``python -m usdibl.cli.focal ...``) with the same error mapping."""
    parser = OneLineParser(prog="usdibl")
    _add_top_flags(parser)
    add_parsers(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    add_common_flags(parser)
    args = merge_common_flags(parser.parse_args(argv))
    _configure_logging(args.verbose, args.quiet)
    try:
        return run_parsed(args, errors)
    finally:
        _quiet_off()


def _quiet_off() -> None:
    """Progress on again once a command is done (``main`` called in-process, twice)."""
    from ..progress import configure

    configure(quiet=False)
