"""The suite's ``sim2real`` spec: trained on a simulated-style dataset, tested for detection on a FAILURE-layout
folder the test builds, imported by the runner; skipped with one line when no such folder is configured."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from conftest import make_episode, write_dataset
from test_import_failure import failure_folder

from clue_ai.cli import main
from clue_ai.sim import CLASSES

TINY_PARAMS = {
    "clue-ai": {"epochs": 1, "hidden": 8, "batch_size": 4, "backbone": "efficientnet_lite0", "trunk": "eager"},
    "fino-net": {"image_size": 40, "channels": [4, 4, 4], "dense": 8, "audio_filters": 4, "epochs": 1},
}


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sim2real")
    episodes = [
        make_episode(f"{label.lower()}-{k}", label, seed=10 * i + k, n_frames=4, size=(40, 40), depth=True)
        for i, label in enumerate(CLASSES)
        for k in range(2)
    ]
    write_dataset(root / "data" / "sim", episodes, classes=CLASSES)
    profile = {"seeds": 1, "params": TINY_PARAMS, "datasets": {"default": {"path": "sim"}}}
    (root / "profile.yaml").write_text(yaml.safe_dump(profile))
    return {"root": root, "raw": failure_folder(root / "failure", 6)}


def _args(setup: dict[str, Path], *extra: str) -> list[str]:
    root = setup["root"]
    return [
        "--profile", str(root / "profile.yaml"), "--tracking-uri", f"sqlite:///{root / 'mlflow.db'}",
        "--data-dir", str(root / "data"), "--cache-dir", str(root / "cache"), *extra,
    ]  # fmt: skip


def test_without_a_real_dataset_the_spec_is_skipped_with_one_line(setup) -> None:
    result = CliRunner().invoke(main, ["bench", "run", "sim2real", *_args(setup)])
    assert result.exit_code == 0, result.output
    assert "sim2real: skipped: the profile configures no dataset 'real'" in result.output
    assert "--set datasets.real=PATH" in result.output and "0 runs planned" in result.output
    out = setup["root"] / "skipped-report"
    rendered = CliRunner().invoke(main, ["bench", "render", "sim2real", "--out", str(out), *_args(setup)])
    assert rendered.exit_code == 0, rendered.output
    assert "Spec `sim2real` — skipped: the profile configures no dataset 'real'" in (out / "README.md").read_text()


def test_trained_on_the_simulator_and_tested_on_an_imported_failure_folder(setup) -> None:
    given = ("--set", f"datasets.real={setup['raw']}")
    result = CliRunner().invoke(main, ["--quiet", "bench", "run", "sim2real", *_args(setup, *given)])
    assert result.exit_code == 0, result.output
    assert "3 runs planned, 0 already recorded, 0 copied from other specs, 3 executed, 0 failed" in result.output
    assert (setup["root"] / "data" / "imported" / "real" / "dataset.yaml").is_file()
    out = setup["root"] / "report"
    rendered = CliRunner().invoke(main, ["bench", "render", "sim2real", "--out", str(out), *_args(setup, *given)])
    assert rendered.exit_code == 0, rendered.output
    rows = (out / "tables" / "sim2real.csv").read_text().splitlines()
    assert [row.split(",")[:2] for row in rows[1:]] == [
        ["CLUE-AI v + a (7 classes)", "classes"],
        ["CLUE-AI v + a (binary)", "binary"],
        ["FINO-Net (binary)", "binary"],
    ]
    assert all(row.split(",")[3] == "6" for row in rows[1:])  # n: the six imported recordings, one seed
    markdown = (out / "tables" / "sim2real.md").read_text()
    assert "| AUROC |" in markdown and "nan" not in markdown
    again = CliRunner().invoke(main, ["--quiet", "bench", "run", "sim2real", *_args(setup, *given)])
    assert "3 already recorded" in again.output  # the import is found again: same fingerprint, same runs
