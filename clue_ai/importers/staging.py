"""Atomic imports: a dataset is built in a staging folder beside ``--out`` and moved into place only
once it is finalised, so ``--out`` never holds a half-written dataset.

The staging folder is ``<out>.import-staging`` (in the same parent, so the final move is a rename).
While an import runs it holds an exclusive ``flock`` on that folder; an import that finds the folder
unlocked knows it was left by an interrupted one (kill -9, power loss) and starts afresh, but only if it
holds the marker file an import puts there: a symlink at that path, or a folder clue-ai did not make, is
refused, so nothing outside ``--out`` is ever deleted or written. Appending
builds the staging folder from hard links to the existing episodes (copies where links are refused),
so nothing is copied and the original is never written to; the finished folder then takes the
original's place in one ``renameat2(RENAME_EXCHANGE)`` where the system has it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from clue_ai.atomic import swap_into_place
from clue_ai.data.native import PARTIAL_PREFIX
from clue_ai.errors import DataError, Problem
from clue_ai.owned import UnsafePath, is_marked, mark, refuse_link

STAGING_SUFFIX = ".import-staging"
STAGING_MARKER = ".clue-ai-import-staging"  # in every staging folder an import made; removed before the move


def staging_path(out: Path) -> Path:
    """Where an import into ``out`` builds its dataset."""
    return out.parent / f"{out.name}{STAGING_SUFFIX}"


def _lock(folder: Path) -> int | None:
    """An fd holding an exclusive lock on ``folder``, or None when another process holds it."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _link_or_copy(source: str, target: str) -> None:
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def _move_into_place(stage: Path, out: Path) -> None:
    (stage / STAGING_MARKER).unlink()  # not carried into the dataset
    swap_into_place(stage, out, STAGING_MARKER)


@contextlib.contextmanager
def staged(out: Path, append: bool, notes: list[str]) -> Iterator[Path]:
    """A fresh staging folder for a dataset to be written to ``out`` (holding the existing episodes when
    ``append``); moved into place when the block completes, removed if it raises. ``notes`` gets a remark
    when an interrupted import's staging folder had to be cleared."""
    stage = staging_path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        stage.mkdir(exist_ok=True)
    except OSError as error:
        raise DataError(Problem(f"cannot create the staging folder {stage}: {error.strerror}")) from None
    refuse_link(stage, "import staging folder")
    fd = _lock(stage)
    if fd is None:
        raise DataError(Problem(f"another import into {out} is running (it holds {stage}); wait for it to finish"))
    if not is_marked(stage, STAGING_MARKER):
        if any(stage.iterdir()):
            os.close(fd)
            raise UnsafePath(
                f"{stage} exists but was not made by a clue-ai import (it has no {STAGING_MARKER}); "
                "nothing was deleted: move it away and rerun"
            )
        mark(stage, STAGING_MARKER)  # new (or empty: nothing to lose)
    try:
        leftovers = [path for path in stage.iterdir() if path.name != STAGING_MARKER]
        if leftovers:
            notes.append(f"removed {stage}, left by an interrupted import")
            for path in leftovers:
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()
        if append:
            for path in out.iterdir():  # everything but the debris of interrupted episode writes
                if path.name.startswith(PARTIAL_PREFIX):
                    continue
                if path.is_dir() and not path.is_symlink():
                    shutil.copytree(path, stage / path.name, copy_function=_link_or_copy, symlinks=True)
                else:
                    _link_or_copy(str(path), str(stage / path.name))
        yield stage
        _move_into_place(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    finally:
        os.close(fd)
