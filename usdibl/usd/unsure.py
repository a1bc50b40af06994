"""Where the spatial stage is unsure, said in the layer: ``UsdIblUnsureAPI`` on the prim.

Issue 12: a region that could be a light or a bright wall, a window or a glossy panel, is
flagged, never silently decided. :func:`author_unsure` applies the API schema (``usdibl:unsure``
token array, ``usdibl:unsure:reason`` string) and :func:`unsure_prims` reads every flag of a
composed stage back (the summary lists them).
"""
from __future__ import annotations

import re
from typing import Sequence

from pxr import Usd, Vt

from ..errors import StageError

__all__ = ["UNSURE_API", "UNSURE_ATTR", "UNSURE_REASON_ATTR", "author_unsure", "unsure_prims"]

UNSURE_API = "UsdIblUnsureAPI"
UNSURE_ATTR = "usdibl:unsure"
UNSURE_REASON_ATTR = "usdibl:unsure:reason"

_TOKEN = re.compile(r"^[a-z][a-z0-9_]*$")


def author_unsure(prim: Usd.Prim, flags: Sequence[str], reasons: Sequence[str]) -> None:
    """Apply ``UsdIblUnsureAPI`` to ``prim`` with ``flags`` (snake_case tokens, appended to any
    already there) and one reason per flag (joined by '; ').

    Raises
    ------
    StageError
        A flag that is not a snake_case token, no reason for a flag, or the schema plugin is
        not registered.
    """
    flags, reasons = [str(f) for f in flags], [str(r) for r in reasons]
    if not flags:
        return
    where = str(prim.GetPath())
    bad = [f for f in flags if not _TOKEN.match(f)]
    if bad:
        raise StageError(f"{where}: unsure flags must be snake_case tokens, got {bad!r}")
    if len(reasons) != len(flags) or not all(r.strip() for r in reasons):
        raise StageError(f"{where}: each unsure flag needs a reason ({len(flags)} flag(s), {len(reasons)} reason(s))")
    if not prim.ApplyAPI(UNSURE_API):
        raise StageError(f"{where}: {UNSURE_API} is not registered (import usdibl before opening stages)")
    tok, why = prim.GetAttribute(UNSURE_ATTR), prim.GetAttribute(UNSURE_REASON_ATTR)
    old = list(tok.Get() or []) if tok.HasAuthoredValue() else []
    old_why = [why.Get()] if why.HasAuthoredValue() and why.Get() else []
    if not tok.Set(Vt.TokenArray(old + flags)) or not why.Set("; ".join(old_why + reasons)):
        raise StageError(f"{where}: could not author {UNSURE_ATTR}")


def unsure_prims(stage: Usd.Stage) -> list[tuple[str, tuple[str, ...], str]]:
    """Every flagged prim of the composed stage: (path, flags, reason), in traversal order."""
    out = []
    for prim in stage.Traverse():
        if not prim.HasAPI(UNSURE_API):
            continue
        flags = tuple(str(t) for t in (prim.GetAttribute(UNSURE_ATTR).Get() or ()))
        if flags:
            out.append((str(prim.GetPath()), flags, str(prim.GetAttribute(UNSURE_REASON_ATTR).Get() or "")))
    return out
