"""The shortcut detector: it must flag a dataset whose recording gives the class away and pass a clean one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from conftest import make_episode, write_dataset

from clue_ai.audit import audit
from clue_ai.cli import main
from clue_ai.data import Dataset

CLASSES = ["SAFE", "LOC", "OTA"]


def _dataset(root: Path, leaky: bool, per_class: int = 12) -> Dataset:
    """Random streams; the duration (and with it every recording count) is the class in the leaky one."""
    rng = np.random.default_rng(0)
    episodes = []
    for k in range(per_class * len(CLASSES)):
        label = CLASSES[k % len(CLASSES)]
        duration = 4.0 + 3.0 * CLASSES.index(label) if leaky else float(rng.uniform(4.0, 10.0))
        episodes.append(
            make_episode(
                f"e{k:03d}", label, seed=k, n_frames=int(duration), size=(12, 16), duration=duration, sample_rate=4000
            )
        )
    return Dataset.open(write_dataset(root, episodes, classes=CLASSES))


def _probe(report, name: str, model: str | None = None):
    return next(p for p in report.probes if p.name == name and (model is None or p.model == model))


def test_the_audit_flags_a_dataset_whose_duration_is_the_class(tmp_path: Path) -> None:
    report = audit(_dataset(tmp_path / "leaky", leaky=True), seeds=3, families=["process", "task"])
    process = _probe(report, "process")
    assert process.macro_f1 > 90 and process.flagged
    assert process.macro_f1_ci[0] <= process.macro_f1 <= process.macro_f1_ci[1]
    assert _probe(report, "task").skipped  # every episode has one task: nothing to learn from it


def test_the_audit_passes_a_clean_dataset_and_writes_its_report(tmp_path: Path) -> None:
    root = tmp_path / "clean"
    _dataset(root, leaky=False)
    args = ["dataset", "audit", str(root), "--seeds", "5", "--out", str(tmp_path / "out"), "--cache-dir", str(tmp_path)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "out" / "dataset-audit.json").read_text())
    assert data["fingerprint"] == Dataset.open(root).fingerprint
    ran = [p for p in data["probes"] if not p["skipped"]]
    assert {(p["name"], p["model"]) for p in ran if p["name"] == "vision"} == {
        ("vision", "pca-logreg"),
        ("vision", "logreg"),
    }
    assert {p["name"] for p in ran} == {"process", "proprio", "audio", "vision"}
    assert not [p for p in ran if p["flagged"]], ran
    assert (tmp_path / "out" / "dataset-audit.png").stat().st_size > 1000
    assert "process" in (tmp_path / "out" / "dataset-audit.md").read_text()


def test_a_missing_modality_is_reported_and_its_probe_skipped(tmp_path: Path) -> None:
    episodes = []
    for k in range(24):
        episode = make_episode(f"e{k:03d}", CLASSES[k % 3], seed=k, n_frames=5, size=(12, 16), sample_rate=4000)
        episode.proprio = episode.proprio_times = None  # like the FAILURE dataset: no gripper stream
        episodes.append(episode)
    dataset = Dataset.open(write_dataset(tmp_path / "ds", episodes, classes=CLASSES))
    report = audit(dataset, seeds=1, families=["proprio", "process"])
    assert "no proprio stream" in _probe(report, "proprio", "logreg").skipped
    assert _probe(report, "process").macro_f1 is not None


def test_bad_thresholds_are_clear_errors(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _dataset(root, leaky=True, per_class=4)
    result = CliRunner().invoke(main, ["dataset", "audit", str(root), "--threshold", "process=high"])
    assert result.exit_code == 1 and "expected PROBE=F1" in result.output
    result = CliRunner().invoke(main, ["dataset", "audit", str(root), "--threshold", "speed=3"])
    assert result.exit_code == 1 and "unknown probe" in result.output


def test_json_output_is_data(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _dataset(root, leaky=True, per_class=6)
    args = ["--quiet", "dataset", "audit", str(root), "--seeds", "1", "--json", "--probe", "process"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["episodes"] == 18 and [p["name"] for p in report["probes"]] == ["process"]


def test_an_imported_failure_dataset_is_audited_without_its_missing_gripper(tmp_path: Path) -> None:
    """The FAILURE layout (no gripper stream, audio missing for some bags) goes through import and audit."""
    from test_import_failure import failure_folder

    root = failure_folder(tmp_path / "failure", 16, audio_every=4)
    imported = CliRunner().invoke(main, ["-q", "import", "failure", str(root), "--out", str(tmp_path / "ds")])
    assert imported.exit_code == 0, imported.output
    args = [
        "-q",
        "dataset",
        "audit",
        str(tmp_path / "ds"),
        "--seeds",
        "2",
        "--json",
        "--cache-dir",
        str(tmp_path / "c"),
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    probes = {(p["name"], p["model"]): p for p in json.loads(result.output)["probes"]}
    assert "no proprio stream" in probes[("proprio", "logreg")]["skipped"]
    assert probes[("process", "forest")]["macro_f1"] is not None and probes[("vision", "pca-logreg")]["features"]
    audio = probes[("audio", "logreg")]
    assert audio["skipped"] is None or "have the audio stream" in audio["skipped"]


def test_the_pretrained_vision_probe_sees_what_the_frames_show_and_reuses_the_store(tmp_path: Path) -> None:
    """Classes that differ only in what the last frames show (a red, green or no patch on noise): ImageNet features
    tell them apart; the same episodes with the patch on every class are at chance. The features are cached."""
    from clue_ai.features.store import FeatureStore

    def dataset(root: Path, visible: bool) -> Dataset:
        episodes = []
        for k in range(30):
            label = CLASSES[k % 3]
            episode = make_episode(f"e{k:03d}", label, seed=k, n_frames=8, size=(48, 64), sample_rate=4000)
            colour = {"SAFE": None, "LOC": (220, 30, 30), "OTA": (30, 220, 30)}[label if visible else "LOC"]
            if colour is not None:
                episode.frames[-3:, 12:36, 16:48] = colour
            episodes.append(episode)
        return Dataset.open(write_dataset(root, episodes, classes=CLASSES))

    store = FeatureStore(tmp_path / "store", device="cpu")
    visible = dataset(tmp_path / "visible", True)
    seen = audit(visible, seeds=3, families=["vision"], store=store)
    pretrained = _probe(seen, "vision", "logreg")
    assert pretrained.features == 3 * 1280 and pretrained.macro_f1 > 80, pretrained
    extracted = store.stats.frames_extracted
    assert extracted > 0
    again = audit(visible, seeds=3, families=["vision"], store=store)
    assert (
        store.stats.frames_extracted == extracted and _probe(again, "vision", "logreg").macro_f1 == pretrained.macro_f1
    )
    hidden = audit(dataset(tmp_path / "hidden", False), seeds=3, families=["vision"], store=store)
    assert _probe(hidden, "vision", "logreg").macro_f1 < 60


def test_the_depth_probe_reads_what_the_depth_shows_and_nothing_else(tmp_path: Path) -> None:
    """Depth where the last frame's box is nearer for one class: the probe finds it; random depth: chance."""
    episodes = []
    for k in range(36):
        label = CLASSES[k % 3]
        episode = make_episode(f"e{k:03d}", label, seed=k, n_frames=5, size=(24, 32), sample_rate=4000, depth=True)
        depth = np.asarray(episode.depth).copy()
        depth[:, :, :] = 1000
        depth[:, 6:12, 4:12] = 0  # a hole, as a real sensor has
        if label == "OTA":
            depth[-1, 10:20, 16:28] = 800  # something stands up in the last frame
        episode.depth = depth
        episodes.append(episode)
    report = audit(Dataset.open(write_dataset(tmp_path / "ds", episodes, classes=CLASSES)), seeds=2, families=["depth"])
    probe = _probe(report, "depth")
    assert probe.features == 2 * 16 * 12 + 2 and probe.macro_f1 > 60  # OTA told apart from the other two
    clean = audit(_dataset(tmp_path / "clean", leaky=False), seeds=2, families=["depth"])
    assert "no depth stream" in _probe(clean, "depth").skipped
