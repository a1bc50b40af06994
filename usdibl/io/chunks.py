"""Chunk folders of a value-clip run: completion markers, install, and leftovers.

A chunk folder (``chunks/<first>_<last>/``) holds one chunk's clip layer, its textures and a
completion marker (:data:`MARKER_NAME`, written last and atomically) that names the chunk's key
(a digest of everything that determines its content) and the blake2b digest of every file in
it. Folders are built under a hidden name and renamed into place, so a crash leaves either a
complete folder or none; anything else (a truncated clip, a missing or stale marker) is
detected by :func:`read_chunk_marker` and the chunk is redone. The clip layers themselves are
USD and written by :mod:`usdibl.usd.clips`.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..errors import StageError
from .staging import atomic_output

__all__ = ["CLIP_NAME", "MARKER_NAME", "CHUNKS_DIR", "chunk_dir_name", "write_chunk_marker", "read_chunk_marker",
           "install_chunk_dir", "remove_stale_chunks", "link_chunk_dir"]

log = logging.getLogger(__name__)

CLIP_NAME = "clip.usdc"
MARKER_NAME = "done.json"
CHUNKS_DIR = "chunks"
_MARKER_VERSION = 1
#: Bytes read at a time when hashing a file (1 MiB: large enough that the hash, not the
#: system calls, is the cost).
_READ_BYTES = 1 << 20


def _digest(path: Path) -> str:
    h = hashlib.blake2b()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_READ_BYTES), b""):
            h.update(block)
    return f"blake2b:{h.hexdigest()}"


def chunk_dir_name(first: int, last: int) -> str:
    """Folder name of the chunk whose outputs are frames ``first..last``: ``1001_1100``."""
    return f"{int(first):04d}_{int(last):04d}"


def _folder_digests(folder: Path) -> dict[str, str]:
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != MARKER_NAME:
            out[p.relative_to(folder).as_posix()] = _digest(p)
    return out


def write_chunk_marker(folder: str | os.PathLike, key: str, payload: Mapping[str, Any]) -> Path:
    """Write ``done.json`` last: the chunk's key, the digest of every file, and ``payload``."""
    folder = Path(folder)
    data = {"usdibl_chunk": _MARKER_VERSION, "key": key, "files": _folder_digests(folder), **dict(payload)}
    path = folder / MARKER_NAME
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(data, sort_keys=True))
    return path


def read_chunk_marker(folder: str | os.PathLike, key: str, *, verify: bool = True) -> dict[str, Any] | None:
    """The marker of a complete chunk folder, or None (missing, stale or damaged; logged).

    Complete means: ``done.json`` parses, names ``key``, and (``verify``) every file it lists
    exists with the recorded blake2b digest and no clip layer is unlisted.
    """
    folder = Path(folder)
    path = folder / MARKER_NAME
    if not folder.is_dir():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        log.info("chunk %s: no valid completion marker (%s); redoing it", folder.name, type(exc).__name__)
        return None
    if not isinstance(data, dict) or data.get("usdibl_chunk") != _MARKER_VERSION or data.get("key") != key:
        log.info("chunk %s: made with other inputs or settings; redoing it", folder.name)
        return None
    files = data.get("files")
    if not isinstance(files, dict) or CLIP_NAME not in files:
        log.info("chunk %s: marker lists no clip layer; redoing it", folder.name)
        return None
    if verify:
        for rel, digest in files.items():
            p = folder / rel
            if not p.is_file() or _digest(p) != digest:
                log.info("chunk %s: %s is missing or differs from its marker; redoing it", folder.name, rel)
                return None
    return data


def install_chunk_dir(partial: str | os.PathLike, final: str | os.PathLike) -> Path:
    """Rename a finished chunk folder into place, replacing whatever (incomplete) was there."""
    partial, final = Path(partial), Path(final)
    for _ in range(3):
        try:
            os.rename(partial, final)
            return final
        except OSError:
            if not final.exists():
                raise
            trash = final.parent / f".{final.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(final, trash)
            shutil.rmtree(trash, ignore_errors=True)
    raise StageError(f"{final}: could not install the chunk folder")


def link_chunk_dir(source: str | os.PathLike, final: str | os.PathLike) -> Path:
    """Give a complete chunk folder of an earlier output a second name in a new staging folder.

    Files are hard links (same bytes, inode and times; nothing copied, the earlier output left
    as it was), copies where the file system cannot link. Built under a hidden name and renamed.
    """
    source, final = Path(source), Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    partial = final.parent / f".{final.name}.link-{uuid.uuid4().hex[:12]}"
    try:
        for p in sorted(source.rglob("*")):
            dst = partial / p.relative_to(source)
            if p.is_dir():
                dst.mkdir(parents=True, exist_ok=True)
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(p, dst)
            except OSError:
                shutil.copy2(p, dst)
        return install_chunk_dir(partial, final)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise


def remove_stale_chunks(chunks_dir: str | os.PathLike, keep: Sequence[str]) -> list[str]:
    """Remove chunk folders not in ``keep`` and leftovers of crashed writers; returns their names."""
    chunks_dir = Path(chunks_dir)
    keep_set = set(keep)
    removed = []
    if chunks_dir.is_dir():
        for p in sorted(chunks_dir.iterdir()):
            if p.is_dir() and p.name not in keep_set:
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p.name)
    return removed
