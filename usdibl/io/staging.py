"""Staged output: atomic files, and output folders written beside OUT and installed at once.

Every stage writes its outputs the same way (:func:`staged_output`):

1. **check** (:func:`check_output`, before any work): OUT must not be an existing file, must not
   contain or lie inside one of the run's inputs (the capture folder, a frame, a layer read with
   ``--from-stage``), must not hold another stage's output, must not lie inside another run's
   output (a folder above it holding an ownership record, except a slot such a record reserves
   for the stage), must be writable, and every entry the stage may replace must have been
   written by this stage: the ownership record says so. A folder with no record is never
   adopted (even one holding the stage's root layer), and an unreadable record is refused;
2. **lock** (:class:`OutputLock`): ``.OUT.usdibl-lock`` beside OUT, held with ``flock`` and
   holding the holder's pid, host and start time; a second live run gets :class:`OutputError`
   "OUT is being written by pid N on HOST since T"; a lock left by a dead process is free (the
   kernel drops a dead process's ``flock``) and is taken over;
3. **stage**: outputs are written into ``.OUT.partial-<pid>_<random>`` beside OUT; staging
   folders of dead runs are recovered (an interrupted install is rolled back or completed) and
   removed; those of live processes are left alone;
4. **install**: entries are moved into OUT one by one (an existing one first renamed to a
   trash name), the ownership record ``OUT/.usdibl-output.json`` next, the root layer last; the
   trash is then removed. On any exception the staging folder is removed and OUT is as it was.

A kill during the work leaves OUT as it was. A kill inside the install (a few renames) leaves
a journal in the staging folder: the next run into OUT rolls it back (the root layer was not
replaced yet: the previous entries go back) or completes it (the root was replaced).

The ownership record (:data:`RECORD_NAME`) lists the stage and every file it installed, sorted,
so a rerun with the same inputs writes the same bytes; usdibl never deletes or replaces a file
in OUT that no record of the same stage lists (a folder written by the stage is replaced whole
only when every file in it is recorded).
"""
from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import shutil
import socket
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

from ..errors import OutputError

__all__ = ["atomic_output", "default_file_mode", "STAGE_ROOTS", "RECORD_NAME", "check_output", "OutputLock",
           "Staging", "staged_output", "pid_alive", "read_record", "record_problem", "check_not_inside_output",
           "check_file_not_in_output", "check_own_folder", "write_folder_record"]

log = logging.getLogger(__name__)

#: The root layer of each stage's output folder: what identifies a folder written before
#: ownership records existed. Order matters for such a folder: a spatial output also holds the
#: focal stage's ``lights.usda``, so the first root found names the folder's stage.
STAGE_ROOTS: Mapping[str, str] = {"spatial": "spatial.usda", "temporal": "temporal.usda", "focal": "lights.usda"}
#: The ownership record in OUT (hidden, deterministic JSON: stage, root, files installed).
RECORD_NAME = ".usdibl-output.json"
_RECORD_VERSION = 1
_JOURNAL = ".usdibl-install.json"
_TRASH = ".usdibl-old-"


# ---------------------------------------------------------------------------------------------
# atomic files

def default_file_mode() -> int:
    """0o666 less the process umask: what an ordinary ``open()`` would have created."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path beside ``path``; on success give it normal permissions and
    rename it over ``path``; on any exception delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# ---------------------------------------------------------------------------------------------
# checks

def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (a zombie counts as gone)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except OSError:
        return True


def read_record(out: Path) -> dict | None:
    """OUT's ownership record, or None (none, or unreadable: then OUT is treated as unowned)."""
    try:
        data = json.loads((out / RECORD_NAME).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("usdibl_output") != _RECORD_VERSION:
        return None
    return data


def _has_record(folder: Path) -> bool:
    path = folder / RECORD_NAME
    return path.exists() or path.is_symlink()


def record_problem(out: Path) -> str | None:
    """One line saying why OUT's ownership record cannot be trusted, or None (valid, or none)."""
    out = Path(out)
    if not _has_record(out):
        return None
    record = read_record(out)
    if record is None or not isinstance(record.get("entries", {}), dict):
        return (f"{out / RECORD_NAME}: unreadable or not a usdibl ownership record; move it away or choose "
                f"another -o")
    return None


def _record_holders(path: Path) -> Iterator[tuple[Path, str]]:
    """``(folder, first component of path below it)`` for every folder above ``path`` holding a record."""
    for folder in path.parents:
        if _has_record(folder):
            yield folder, path.relative_to(folder).parts[0]


def check_not_inside_output(out: str | os.PathLike, *, stage: str) -> None:
    """Refuse an output folder that lies inside another run's output (a folder above it has a record).

    The one exception is a slot a folder record reserves for this stage (the demo's
    ``OUT/temporal`` for the temporal stage): its ``outputs`` maps the slot's name to the stage.

    Raises
    ------
    OutputError
        One line naming the folder whose record owns ``out``.
    """
    out = Path(out).resolve()
    for folder, first in _record_holders(out):
        record = read_record(folder)
        slots = record.get("outputs", {}) if record is not None else {}
        if isinstance(slots, dict) and slots.get(first) == stage and out == folder / first:
            continue
        owner = record.get("stage") if record is not None else "an unreadable record"
        raise OutputError(f"{out}: lies inside {folder}, the output of usdibl {owner} ({folder / RECORD_NAME}); "
                          f"choose another -o")


def check_file_not_in_output(path: str | os.PathLike) -> None:
    """Refuse an output file that would land in an entry some usdibl output records (or replace its
    record), or below a folder whose record cannot be read.

    Raises
    ------
    OutputError
        One line naming the file and the output that owns it.
    """
    path = Path(path).absolute()
    path = path.parent.resolve() / path.name
    for folder, first in _record_holders(path):
        record = read_record(folder)
        entries = record.get("entries", {}) if record is not None else None
        slots = record.get("outputs", {}) if record is not None else {}
        if isinstance(slots, dict) and first in slots and _has_record(folder / first) and path != folder / first:
            continue        # a slot holding a stage's output: that output's own record decides
        if record is None or not isinstance(entries, dict) or first in entries or first == RECORD_NAME \
                or first == record.get("root"):
            owner = record.get("stage") if record is not None else "an unreadable record"
            raise OutputError(f"{path}: lies in {folder / first}, written by usdibl {owner} "
                              f"({folder / RECORD_NAME}); choose another -o")


def _folder_stage(out: Path, record: dict | None) -> str | None:
    """The stage whose output OUT holds: from the record, else from the root layers present."""
    if record is not None:
        return str(record.get("stage"))
    for stage, root in STAGE_ROOTS.items():
        if (out / root).is_file():
            return stage
    return None


def _is_within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _check_inputs(out: Path, inputs: Iterable[str | os.PathLike]) -> None:
    seen: set[Path] = set()
    for raw in inputs:
        p = Path(raw).resolve()
        if p in seen:
            continue
        seen.add(p)
        if _is_within(p, out):
            raise OutputError(f"{out}: output folder holds an input of this run ({p}); choose another -o")
        if p.is_dir() and _is_within(out, p):
            raise OutputError(f"{out}: output folder lies inside an input folder of this run ({p}); "
                              f"choose another -o")


def _check_writable(out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise OutputError(f"{out}: exists and is not a folder; choose another -o")
        if not os.access(out, os.W_OK | os.X_OK):
            raise OutputError(f"{out}: output folder is not writable")
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot create the output beside it ({parent} is not a writable folder)")


def _unrecorded(out: Path, name: str, recorded: Sequence[str] | None) -> str | None:
    """A file under ``OUT/name`` that the record does not list (None if all are listed)."""
    path = out / name
    if recorded is None:
        return str(path)
    if path.is_dir():
        known = set(recorded)
        for p in sorted(path.rglob("*")):
            if (p.is_file() or p.is_symlink()) and p.relative_to(out).as_posix() not in known:
                return str(p)
    return None


def check_output(out: str | os.PathLike, *, stage: str, claims: Sequence[str] = (),
                 inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check that ``out`` may receive ``stage``'s output; touches nothing.

    Parameters
    ----------
    out : path
        The output folder.
    stage : str
        The stage's name (a key of :data:`STAGE_ROOTS`, or another name for a new stage).
    claims : sequence of str
        Top-level names in OUT the stage may write (files or folders, the root layer included).
    inputs : iterable of path
        The run's inputs: folders (the capture folder) must neither hold nor contain OUT;
        files (frames, ``--from-stage`` layers) must not lie inside OUT.

    Returns
    -------
    Path
        ``out`` resolved.

    Raises
    ------
    OutputError
        One line naming the path and the problem.
    """
    out = Path(out).resolve()
    _check_writable(out)
    _check_inputs(out, inputs)
    check_not_inside_output(out, stage=stage)
    if not out.is_dir():
        return out
    problem = record_problem(out)
    if problem is not None:
        raise OutputError(problem)
    record = read_record(out)
    owner = _folder_stage(out, record)
    if owner is not None and owner != stage:
        raise OutputError(f"{out}: holds the output of usdibl {owner} ({STAGE_ROOTS.get(owner, RECORD_NAME)}); "
                          f"write the {stage} output to another folder")
    present = [name for name in claims if (out / name).exists() or (out / name).is_symlink()]
    if record is None and present and owner == stage:   # never adopted: only a record says usdibl wrote it
        name = next((n for n in present if (out / n).is_dir()), present[0])   # a folder first: files at risk
        shown = f"{name}/" if (out / name).is_dir() else name
        raise OutputError(f"{out} holds {shown} that usdibl did not record writing; move it away or "
                          f"choose another -o")
    if record is None and present:
        raise OutputError(f"{out / present[0]}: exists and was not written by usdibl {stage}; move it away or "
                          f"choose another -o")
    files = _recorded_files(record) if record is not None else []
    for name in present:
        if name not in record.get("entries", {}):
            raise OutputError(f"{out / name}: exists and was not written by usdibl {stage}; move it away or "
                              f"choose another -o")
        bad = _unrecorded(out, name, files)
        if bad is not None:
            raise OutputError(f"{bad}: was not written by usdibl {stage} (not in {out / RECORD_NAME}); move it "
                              f"away or choose another -o")
    return out


def check_own_folder(out: str | os.PathLike, *, stage: str) -> Path:
    """Check that ``out`` may receive a whole-folder output of ``stage`` (the demo, a sample
    capture) that overwrites its own earlier files in place; touches nothing.

    Refused: an existing file; a folder inside another run's output; a non-empty folder without
    a valid ownership record of ``stage`` (a capture, a user's folder, another stage's output).

    Returns
    -------
    Path
        ``out`` resolved.

    Raises
    ------
    OutputError
        One line naming the path and the problem.
    """
    out = Path(out).resolve()
    _check_writable(out)
    check_not_inside_output(out, stage=stage)
    if not out.is_dir() or not any(out.iterdir()):
        return out
    problem = record_problem(out)
    if problem is not None:
        raise OutputError(problem)
    record = read_record(out)
    if record is None:
        raise OutputError(f"{out}: is not empty and holds no usdibl {stage} output (no {RECORD_NAME}); choose an "
                          f"empty or new folder for -o")
    if record.get("stage") != stage:
        raise OutputError(f"{out}: holds the output of usdibl {record.get('stage')}; write the {stage} output to "
                          f"another folder")
    return out


def write_folder_record(out: str | os.PathLike, *, stage: str, entries: Iterable[str],
                        outputs: Mapping[str, str] | None = None) -> Path:
    """Write OUT's ownership record for a whole-folder output (see :func:`check_own_folder`).

    Parameters
    ----------
    out : path
        The output folder (created if missing).
    stage : str
        What wrote it (``"demo"``, ``"samples make temporal"``).
    entries : iterable of str
        The top-level names it writes.
    outputs : mapping of str to str, optional
        Sub-folders reserved for a stage's own output (name -> stage), allowed by
        :func:`check_not_inside_output`.

    Returns
    -------
    Path
        The record's path. Its bytes depend only on the arguments (a rerun writes the same).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data: dict = {"usdibl_output": _RECORD_VERSION, "stage": stage, "root": None,
                  "entries": {name: None for name in sorted(set(entries)) if name != RECORD_NAME}}
    if outputs:
        data["outputs"] = {k: outputs[k] for k in sorted(outputs)}
    with atomic_output(out / RECORD_NAME) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    return out / RECORD_NAME


def _recorded_files(record: Mapping) -> list[str]:
    out = []
    for name, files in record.get("entries", {}).items():
        out.extend(files if isinstance(files, list) else [name])
    return out


# ---------------------------------------------------------------------------------------------
# the lock

class OutputLock:
    """An exclusive lock on an output folder: ``flock`` on ``.OUT.usdibl-lock`` beside it.

    The file holds ``{"pid", "host", "since"}`` of the holder for the message a second run
    gets. The kernel releases a ``flock`` when its holder dies, so a lock file left by a killed
    run is simply taken over.
    """

    def __init__(self, out: Path):
        self.out = Path(out)
        self.path = self.out.parent / f".{self.out.name}.usdibl-lock"
        self._fd: int | None = None

    def acquire(self) -> "OutputLock":
        """Take the lock or raise :class:`OutputError` naming the live holder."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    raise OutputError(f"{self.out}: cannot lock the output ({exc.strerror})") from None
                raise OutputError(f"{self.out} is being written by {self._holder()}; wait for it or choose "
                                  f"another -o") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:        # the previous holder removed the file as we opened it: retry
                os.close(fd)
                continue
            info = {"pid": os.getpid(), "host": socket.gethostname(),
                    "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(info).encode())
            self._fd = fd
            return self
        raise OutputError(f"{self.out}: could not take the output lock {self.path}")

    def _holder(self) -> str:
        try:
            info = json.loads(self.path.read_text())
            return f"pid {info['pid']} on {info['host']} since {info['since']}"
        except (OSError, ValueError, KeyError, TypeError):
            return "another process"

    def release(self) -> None:
        """Remove the lock file and drop the lock (in that order: no one locks a removed file)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


# ---------------------------------------------------------------------------------------------
# staging and install

@dataclass
class Staging:
    """A staged output being written: ``path`` (the staging folder) is installed into ``out``.

    ``previous`` lists staging folders of dead runs into the same OUT (already recovered),
    whose complete pieces a resuming stage may move into ``path`` before they are removed at
    the end of the run.
    """

    out: Path
    path: Path
    stage: str
    root: str
    previous: list[Path] = field(default_factory=list)
    installed: bool = False

    def install(self) -> Path:
        """Move the staged entries into OUT, the ownership record next, the root layer last."""
        if self.installed:
            return self.out
        if not (self.path / self.root).is_file():
            raise OutputError(f"{self.out / self.root}: the stage wrote no root layer")
        self.out.mkdir(parents=True, exist_ok=True)
        (self.path / RECORD_NAME).unlink(missing_ok=True)   # a nested stage's record is not ours
        names = sorted(p.name for p in self.path.iterdir() if p.name not in (self.root, _JOURNAL))
        _write_record(self.path / RECORD_NAME, self.out, self.path, self.stage, self.root, names)
        order = names + [RECORD_NAME, self.root]
        trash = {n: f"{_TRASH}{n}-{os.getpid()}" for n in order}
        (self.path / _JOURNAL).write_text(json.dumps({"root": self.root, "order": order, "trash": trash}))
        _apply(self.out, self.path, order, trash)
        self.installed = True
        return self.out


def _write_record(path: Path, out: Path, staging: Path, stage: str, root: str, names: Sequence[str]) -> None:
    """The record after the install: the staged entries plus earlier recorded ones still in OUT."""
    entries: dict[str, list[str] | None] = {}
    old = read_record(out)
    if old is not None and old.get("stage") == stage:
        for name, files in old.get("entries", {}).items():
            if (out / name).exists():
                entries[name] = files
    for name in [*names, root]:
        p = staging / name
        if p.is_dir():
            entries[name] = sorted(q.relative_to(staging).as_posix() for q in p.rglob("*")
                                   if q.is_file() or q.is_symlink())
        else:
            entries[name] = None
    data = {"usdibl_output": _RECORD_VERSION, "stage": stage, "root": root,
            "entries": {k: entries[k] for k in sorted(entries)}}
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def _apply(out: Path, staging: Path, order: Sequence[str], trash: Mapping[str, str]) -> None:
    """The renames of an install (also used to complete an interrupted one), then the trash."""
    for name in order:
        src, dst = staging / name, out / name
        if not src.exists() and not src.is_symlink():
            continue          # moved already (an interrupted install being completed)
        if dst.exists() or dst.is_symlink():
            os.replace(dst, out / trash[name])
        os.replace(src, dst)
    for name in order:
        _remove(out / trash[name])


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _recover(out: Path, staging: Path) -> None:
    """Finish a dead run's interrupted install: back out (root not yet moved) or complete it."""
    try:
        journal = json.loads((staging / _JOURNAL).read_text())
    except (OSError, ValueError):
        return
    order, trash, root = journal["order"], journal["trash"], journal["root"]
    if (staging / root).exists():       # the root layer was not replaced: put the old entries back
        for name in order:
            old, dst = out / trash[name], out / name
            if old.exists() or old.is_symlink():
                if dst.exists() or dst.is_symlink():
                    _remove(dst)
                os.replace(old, dst)
        log.warning("%s: rolled back an install interrupted by a dead run (%s)", out, staging.name)
    else:
        _apply(out, staging, order, trash)
        log.warning("%s: completed an install interrupted by a dead run (%s)", out, staging.name)


def _staging_owner(path: Path, prefix: str) -> int | None:
    head = path.name[len(prefix):].split("_", 1)[0]
    return int(head) if head.isdigit() else None


def _dead_stagings(out: Path) -> list[Path]:
    """Staging folders beside OUT whose owner is gone (interrupted installs recovered first)."""
    prefix = f".{out.name}.partial-"
    dead = []
    for p in sorted(out.parent.glob(f"{prefix}*")):
        pid = _staging_owner(p, prefix)
        if pid is not None and pid != os.getpid() and pid_alive(pid):
            continue
        if pid == os.getpid():
            continue
        if out.is_dir():
            _recover(out, p)
        dead.append(p)
    return dead


@contextmanager
def staged_output(out: str | os.PathLike, *, stage: str, root: str, claims: Sequence[str] = (),
                  inputs: Iterable[str | os.PathLike] = ()) -> Iterator[Staging]:
    """Check OUT, lock it, and yield a :class:`Staging` whose folder the stage writes into.

    On a normal exit the staging is installed (unless the body called ``install()`` itself);
    on any exception it is removed and OUT is as it was. Staging folders of dead runs are
    removed at the end either way; the lock is released last.

    Parameters
    ----------
    out : path
        The output folder.
    stage : str
        The stage's name (``"temporal"``, ``"focal"``, ``"spatial"``).
    root : str
        The root layer's file name (installed last).
    claims : sequence of str
        Top-level names the stage may write besides ``root`` (checked before any work).
    inputs : iterable of path
        The run's inputs (see :func:`check_output`).

    Raises
    ------
    OutputError
        Before any work: the checks of :func:`check_output`, or a live run holds the lock.
    """
    out = check_output(out, stage=stage, claims=[root, *claims], inputs=inputs)
    lock = OutputLock(out).acquire()
    try:
        out = check_output(out, stage=stage, claims=[root, *claims], inputs=())   # OUT as the lock found it
        previous = _dead_stagings(out)
        path = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-{os.getpid()}_", dir=out.parent))
        st = Staging(out, path, stage, root, previous)
        try:
            yield st
            st.install()
        finally:
            _remove(path)
            for p in previous:
                _remove(p)
    finally:
        lock.release()
