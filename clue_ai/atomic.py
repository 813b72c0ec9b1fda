"""Writes a kill cannot leave half done: a file replaced in one rename, a folder swapped whole.

A report, a model or a dataset written in place and interrupted (kill -9, a full disk) would be left
truncated, or mixed from two writes, and look complete. Each such write goes to a temporary name beside
its target and takes the target's place in one ``rename``; a folder is built beside its target and
exchanged with it (:func:`exchange`), so a reader sees the old whole or the new whole.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import shutil
import uuid
from pathlib import Path

from clue_ai.owned import mark


def write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` in one rename (a link at ``path`` is replaced, not followed)."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # a failed write leaves no temporary behind


def write_text(path: Path, text: str) -> None:
    """:func:`write_bytes` of ``text`` in UTF-8."""
    write_bytes(path, text.encode("utf-8"))


def exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the system cannot."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def swap_into_place(stage: Path, target: Path, marker: str) -> None:
    """Put the folder ``stage`` at ``target``: one rename where ``target`` is absent or empty, else one
    :func:`exchange` (two renames, a moment without ``target``, where the system lacks it). The folder it replaced
    is marked with ``marker`` before it is deleted, so a kill during the deletion leaves it to the next writer to
    clear; a link at ``target`` goes, never what it points to."""
    if not target.exists() or not any(target.iterdir()):
        os.rename(stage, target)  # replaces an empty folder
        return
    if not exchange(stage, target):
        old = target.parent / f".{target.name}.replaced-{uuid.uuid4().hex[:8]}"
        os.rename(target, old)
        os.rename(stage, target)
        stage = old
    if stage.is_symlink():
        stage.unlink()
    else:
        mark(stage, marker)
        shutil.rmtree(stage, ignore_errors=True)
