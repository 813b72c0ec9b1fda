"""Interrupted-write cleanup never follows a link: a ``.partial-*`` or episode folder that is a symlink is refused."""

from __future__ import annotations

import pytest

from clue_ai.data import DatasetWriter
from clue_ai.owned import UnsafePath
from tests.conftest import make_episode


def _writer(root, resume: bool = False) -> DatasetWriter:
    return DatasetWriter(root, name="t", classes=["SAFE", "LOC"], resume=resume)


def test_resuming_refuses_a_symlinked_partial_folder(tmp_path):
    root = tmp_path / "sim"
    _writer(root)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "precious.txt").write_text("kept")
    (root / ".partial-ep0-1234abcd").symlink_to(elsewhere)
    with pytest.raises(UnsafePath, match=r"\.partial-ep0-1234abcd is a symbolic link"):
        _writer(root, resume=True)
    assert (elsewhere / "precious.txt").read_text() == "kept"


def test_overwriting_a_symlinked_episode_folder_is_refused(tmp_path):
    root = tmp_path / "sim"
    writer = _writer(root)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "precious.txt").write_text("kept")
    (root / "ep0").symlink_to(elsewhere)
    with pytest.raises(UnsafePath, match="ep0 is a symbolic link"):
        writer.write(make_episode("ep0", "SAFE"), overwrite=True)
    assert (elsewhere / "precious.txt").read_text() == "kept"
    assert not any(p.name.startswith(".partial-") for p in root.iterdir())
