"""Checks on the paths a command will write, made before any work starts.

Every check raises :class:`usdibl.errors.OutputError` naming the path and the problem; nothing
has been read, computed or written when it does. The stages check again where they write (the
staging folder, the lock): these checks only make the common mistakes fail first and fast.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from ..errors import OutputError
from ..io.staging import check_file_not_in_output

__all__ = ["check_output_folder", "check_output_file", "nearest_existing"]


def nearest_existing(path: Path) -> Path:
    """``path`` itself if it exists, else its closest existing ancestor."""
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def check_output_folder(path: str | os.PathLike, flag: str = "-o") -> Path:
    """An output folder the stage may create or replace.

    Refused: an existing file (or anything else that is not a folder) at ``path``; a folder, or
    the folder it would be created in, that this process may not write.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder ({flag} names the output folder)")
    if out.is_dir() and not _writable(out):
        raise OutputError(f"{out}: the output folder is read-only ({flag})")
    parent = nearest_existing(out.absolute().parent)
    if not parent.is_dir():
        raise OutputError(f"{out}: cannot be created, {parent} is not a folder ({flag})")
    if not _writable(parent):
        raise OutputError(f"{out}: cannot write in {parent} (read-only) ({flag})")
    return out


def check_output_file(path: str | os.PathLike, *, flag: str = "-o", suffixes: tuple[str, ...] = (".exr",),
                      inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """An output file the command writes atomically (a temporary name beside it, then a rename).

    Refused: a folder at ``path``; a name whose suffix is not one of ``suffixes`` (the writer
    would put OpenEXR bytes under a .png name); ``path`` equal to one of ``inputs``; a parent
    folder that is missing or read-only; a path inside an entry that a usdibl output records
    (:func:`usdibl.io.staging.check_file_not_in_output`: e.g. a texture its lights layer uses).
    """
    out = Path(path)
    if out.is_dir():
        raise OutputError(f"{out}: is a folder ({flag} names the output file)")
    if out.suffix.lower() not in suffixes:
        raise OutputError(f"{out}: {flag} must end in {' or '.join(suffixes)} (the file written is "
                          f"{'an OpenEXR image' if suffixes == ('.exr',) else 'of that type'})")
    for given in inputs:
        if _same(out, Path(given)):
            raise OutputError(f"{out}: {flag} is an input of this command; refusing to overwrite it")
    parent = out.absolute().parent
    if not parent.is_dir():
        raise OutputError(f"{out}: the folder {parent} does not exist ({flag})")
    if not _writable(parent):
        raise OutputError(f"{out}: cannot write in {parent} (read-only) ({flag})")
    check_file_not_in_output(out)
    return out
