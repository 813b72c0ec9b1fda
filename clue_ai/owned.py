"""Folders the suite cleans or replaces are only those it made: never through a symbolic link, never one
without its marker.

A symlink at a path the suite believes it created (an import's staging folder, an interrupted
episode write, a feature-store context, a model folder) would make a cleanup delete, or a write
land, outside the folders a user named. Each such place calls :func:`refuse_link` before it touches
the path, and folders the suite empties carry a marker file (:func:`mark`, :func:`is_marked`) so
that a folder someone else made is refused rather than cleared.
"""

from __future__ import annotations

from pathlib import Path

from clue_ai.errors import ConfigError


class UnsafePath(ConfigError):
    """A path the suite was about to clean or write through is a link, or was not made by the suite."""


def refuse_link(path: Path, what: str) -> None:
    """Raise :class:`UnsafePath` when ``path`` (``what`` it should be) is a symbolic link."""
    if path.is_symlink():
        raise UnsafePath(
            f"{path} is a symbolic link (to {path.readlink()}), not the {what} clue-ai made; "
            "nothing was deleted or written: remove the link and rerun"
        )


def mark(folder: Path, marker: str) -> None:
    """Record that the suite made ``folder`` (an empty marker file named ``marker``)."""
    (folder / marker).touch()


def is_marked(folder: Path, marker: str) -> bool:
    """Whether ``folder`` holds the suite's ``marker`` as a plain file (a link does not count)."""
    path = folder / marker
    return path.is_file() and not path.is_symlink()


def file_in_the_way(path: Path) -> Path | None:
    """The first of ``path``'s parents that is a file, where nothing can be written below it (None: none is)."""
    return next((parent for parent in path.parents if parent.exists() and not parent.is_dir()), None)
