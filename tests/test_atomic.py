"""A file replaced atomically is the old one or the new one, never a truncated mix (:mod:`clue_ai.atomic`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from clue_ai import atomic


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "README.md"
    atomic.write_text(target, "the finished report")
    real = Path.write_bytes

    def disk_full(self: Path, data: bytes) -> int:
        real(self, data[:5])  # a part written, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", disk_full)
    with pytest.raises(OSError, match="No space left"):
        atomic.write_text(target, "a new report, much longer than the old one")
    monkeypatch.undo()
    assert target.read_text() == "the finished report" and sorted(p.name for p in tmp_path.iterdir()) == [target.name]


def test_two_folders_are_exchanged_whole(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "model").write_text("new")
    (b / "model").write_text("old")
    assert atomic.exchange(a, b)  # Linux: renameat2
    assert (b / "model").read_text() == "new" and (a / "model").read_text() == "old"
