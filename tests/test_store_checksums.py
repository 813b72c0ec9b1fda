"""Checksummed feature-store entries: damage is detected on read and recomputed; ``clue-ai cache verify``."""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.features import BackboneSpec, CorruptEntry, FeatureStore, read_entry, verify_store, write_entry
from clue_ai.preprocess import PreprocessConfig
from tests.conftest import make_episode

PRE = PreprocessConfig(sample_hz=1.0, max_frames=2, window_s=2.0)
RESNET = BackboneSpec(name="resnet18", pooling="avg", pretrained="random", precision="fp32")
FP = "sha256:test"


def zero_after_header(path: Path) -> None:
    """Zero the array data of an entry, leaving the zip and .npy headers intact (a silent-corruption case)."""
    raw = bytearray(path.read_bytes())
    header = raw.index(b"\x93NUMPY")
    data = header + 128  # np.save pads the .npy header to 128 bytes for these shapes
    raw[data : data + 400] = bytes(400)
    path.write_bytes(bytes(raw))


@pytest.fixture
def filled(tmp_path):
    store = FeatureStore(tmp_path / "fs")
    episodes = [make_episode(f"ep{i}", "SAFE", seed=i, n_frames=2) for i in range(2)]
    for episode in episodes:
        episode.dataset_fingerprint = FP
    reference = store.visual(episodes, RESNET, PRE)
    store.mfcc(episodes, PRE)
    return tmp_path / "fs", episodes, reference


def test_an_entry_round_trips_and_any_damage_is_detected(tmp_path):
    path = tmp_path / "e.npz"
    array = np.random.default_rng(0).random(300, dtype=np.float32)
    write_entry(path, array)
    np.testing.assert_array_equal(read_entry(path), array)
    zero_after_header(path)
    with pytest.raises(CorruptEntry, match="CRC"):
        read_entry(path)
    path.write_bytes(b"\x93NUMPY\x01\x00v\x00{'descr': '<f4', 'fortran_order': False, 'shape': (300,), }")
    with pytest.raises(CorruptEntry):
        read_entry(path)
    with pytest.raises(FileNotFoundError):
        read_entry(tmp_path / "absent.npz")


def test_zeroed_data_is_recomputed_and_logged_once(filled, caplog):
    root, episodes, reference = filled
    entries = sorted((root / "visual").rglob("*.npz"))
    assert len(entries) == 4
    for entry in entries[:2]:
        zero_after_header(entry)
    store = FeatureStore(root)
    with caplog.at_level(logging.WARNING, logger="clue_ai.features.store"):
        again = store.visual(episodes, RESNET, PRE)
    assert store.stats.corrupt_entries == 2 and store.stats.frames_extracted == 2 and store.stats.cache_hits == 2
    assert len([r for r in caplog.records if "corrupt feature-store entry" in r.message]) == 1
    for a, b in zip(reference, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert verify_store(root).problems == 0  # the recomputed entries are valid again


def test_verify_finds_and_fixes_damage(filled):
    root, _, _ = filled
    clean = verify_store(root)
    assert clean.entries == 6 and clean.problems == 0 and clean.bytes > 0  # 4 frames + 2 MFCCs
    entry = sorted((root / "mfcc").rglob("*.npz"))[0]
    zero_after_header(entry)
    context = next((root / "visual").iterdir())
    (context / "key.json").write_text('{"edited": true}')
    stale = context / ".000000.npz.dead.tmp"
    stale.write_bytes(b"left by a killed writer")
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    fresh = context / ".000001.npz.live.tmp"  # a writer may still be busy with it: left alone
    fresh.write_bytes(b"being written")
    report = verify_store(root)
    assert report.corrupt == [str(entry.relative_to(root))]
    assert report.bad_keys == [str((context / "key.json").relative_to(root))]
    assert report.stale_temporaries == [str(stale.relative_to(root))] and report.problems == 3
    fixed = verify_store(root, fix=True)
    assert fixed.removed == 3 and fixed.problems == 0
    assert not entry.exists() and not stale.exists() and fresh.exists()
    assert verify_store(root).problems == 1  # the missing key.json stays a problem until a run rewrites it


def test_cache_verify_command(filled):
    root, _, _ = filled
    runner = CliRunner()
    ok = runner.invoke(main, ["cache", "verify", "--cache", str(root), "--json"])
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.stdout)["entries"] == 6
    zero_after_header(sorted((root / "visual").rglob("*.npz"))[0])
    bad = runner.invoke(main, ["cache", "verify", "--cache", str(root)])
    assert bad.exit_code == 1 and "1 corrupt" in bad.stdout
    fixed = runner.invoke(main, ["cache", "verify", "--cache", str(root), "--fix", "--json"])
    assert fixed.exit_code == 0 and json.loads(fixed.stdout)["removed"] == 1
    missing = runner.invoke(main, ["cache", "verify", "--cache", str(root / "nowhere")])
    assert missing.exit_code == 1 and "no feature store" in missing.output


def test_verify_reports_the_store_version_it_checks(filled):
    root, _, _ = filled
    result = CliRunner().invoke(main, ["cache", "verify", "--cache", str(root)])
    assert result.exit_code == 0 and "this store is version 2" in result.stdout
    assert "(store version 1)" not in result.stdout


def test_fix_never_deletes_through_a_symlinked_context(filled, tmp_path):
    root, _, _ = filled
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "ep0").mkdir(parents=True)
    (elsewhere / "ep0" / "precious.npz").write_bytes(b"not a store entry")
    (root / "visual" / ("0" * 32)).symlink_to(elsewhere)
    result = CliRunner().invoke(main, ["cache", "verify", "--cache", str(root), "--fix"])
    assert result.exit_code == 1 and "is a symbolic link" in result.output
    assert (elsewhere / "ep0" / "precious.npz").read_bytes() == b"not a store entry"
