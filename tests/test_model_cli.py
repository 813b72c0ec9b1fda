"""``clue-ai train / evaluate / identify`` end to end on a tiny native dataset."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from clue_ai.cli import main
from tests.conftest import make_episode, write_dataset

CLASSES = ["SAFE", "LOC"]
SETTINGS = [
    "--set", "backbone=resnet18",
    "--set", "pretrained=random",
    "--set", "batch_size=4",
    "--set", "preprocess.max_frames=3",
    "--set", "preprocess.sample_hz=1.0",
    "--set", "preprocess.window_s=2.0",
]  # fmt: skip


def cli(*args: str, features: str | None = None):
    """Run ``clue-ai ARGS`` (with ``--cache-dir`` when given) and return click's result."""
    return CliRunner().invoke(main, [*args, *(["--cache-dir", features] if features else [])])


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    episodes = [
        make_episode(f"{c.lower()}-{k}", c, seed=10 * i + k, n_frames=4)
        for i, c in enumerate(CLASSES)
        for k in range(5)
    ]
    dataset = write_dataset(root / "ds", episodes, classes=CLASSES)
    config = root / "model.yaml"
    config.write_text("epochs: 4\nlr: 0.001\npreprocess:\n  include_end_frame: true\n")
    runner = CliRunner()
    args = ["train", str(dataset), "--config", str(config), *SETTINGS, "--out", str(root / "model"), "--seed", "1"]
    first = runner.invoke(main, [*args, "--cache-dir", str(root / "fs")])
    assert first.exit_code == 0, first.output + str(first.exception)
    return root, dataset, first


def test_train_scores_the_test_split_and_saves_the_model(workspace):
    root, _, result = workspace
    assert "test (2 episodes): precision" in result.stdout
    config = json.loads((root / "model" / "method.json").read_text())
    assert config["method"] == "clue-ai"
    assert config["params"]["epochs"] == 4 and config["params"]["backbone"] == "resnet18"
    assert config["preprocess"]["max_frames"] == 3 and config["training"]["seed"] == 1
    assert len(config["training"]["train_ids"]) == 8 and len(config["training"]["test_ids"]) == 2
    assert "30 frames extracted in " in result.stderr  # 10 episodes × 3 frames


def test_a_second_training_run_extracts_nothing(workspace):
    root, dataset, _ = workspace
    args = ["-q", "train", str(dataset), *SETTINGS, "--set", "epochs=1", "--out", str(root / "again"), "--all"]
    result = CliRunner().invoke(main, [*args, "--cache-dir", str(root / "fs")])
    assert result.exit_code == 0, result.output
    assert result.stdout == "" and result.stderr == ""  # --quiet, and no test split with --all
    assert json.loads((root / "again" / "method.json").read_text())["training"]["split"] == "all"
    probe = cli(
        "train", str(dataset), *SETTINGS, "--set", "epochs=1", "--out", str(root / "m3"), features=str(root / "fs")
    )
    assert "0 frames extracted in 0 backbone passes, 30 read from the cache" in probe.stderr


def test_evaluate_json(workspace):
    root, dataset, _ = workspace
    result = CliRunner().invoke(
        main, ["evaluate", str(root / "model"), str(dataset), "--json", "--cache-dir", str(root / "fs")]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["episodes"] == 2 and report["seed"] == 1 and report["weights"]["weights"] == "random"
    trained = json.loads((root / "model" / "method.json").read_text())["training"]["test_scores"]
    assert report["scores"]["f1"] == trained["f1"]  # evaluate reproduces what train printed
    assert 0 <= report["scores"]["f1"] <= 1 and len(report["scores"]["confusion"]) == 2
    every = cli("evaluate", str(root / "model"), str(dataset), "--all", "--noise", "0.2", features=str(root / "fs"))
    assert every.exit_code == 0 and "all (10 episodes)" in every.stdout


@pytest.mark.parametrize(
    ("class_map", "message"),
    [
        ("SAF=SAFE,*=LOC", "class map sources ['SAF'] are not classes of the model"),  # would fall to * silently
        ("SAFE=LOC,SAFE=SAFE,*=LOC", "'SAFE' is mapped twice"),
        ("SAFE=NOPE,*=LOC", "class map targets ['NOPE'] are not classes of the test data"),
    ],
)
def test_a_class_map_is_checked_against_the_model_and_the_data_before_any_episode_is_read(
    workspace, class_map, message, tmp_path
):
    root, dataset, _ = workspace
    result = cli("evaluate", str(root / "model"), str(dataset), "--class-map", class_map, features=str(tmp_path))
    assert result.exit_code == 1 and message in result.stderr
    assert not any(tmp_path.rglob("*.npz*"))  # no frame was extracted


def test_identify_prints_class_probabilities_attention_and_gradcam(workspace):
    root, dataset, _ = workspace
    png = root / "cam.png"
    args = ["identify", str(dataset / "loc-0"), "--model", str(root / "model"), "--gradcam", str(png), "--frame", "3"]
    result = CliRunner().invoke(main, [*args, "--json", "--cache-dir", str(root / "fs")])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["predicted"] in CLASSES and sum(report["probabilities"].values()) == pytest.approx(1.0)
    assert [f["index"] for f in report["frames"]] == [0, 2, 3]
    assert sum(f["attention"] for f in report["frames"]) == pytest.approx(1.0)
    assert report["gradcam"]["frame_index"] == 3 and png.stat().st_size > 0
    text = cli("identify", str(dataset / "loc-0"), "--model", str(root / "model"), features=str(root / "fs"))
    assert text.exit_code == 0 and "attention per frame" in text.stdout and "probabilities" in text.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "backbone=vgg19"], "backbone"),
        (["--set", "modalities=[]"], "at least one modality"),
        (["--set", "epochs"], "expected KEY=VALUE"),
        (["--set", "preprocess.max_frames=0"], "max_frames"),
    ],
)
def test_train_reports_bad_settings_as_errors(workspace, args, message):
    root, dataset, _ = workspace
    result = CliRunner().invoke(main, ["train", str(dataset), *args, "--out", str(root / "bad")])
    assert result.exit_code == 1 and message in result.stderr and "Traceback" not in result.stderr


def test_identify_with_a_model_that_sees_no_frames_explains_nothing_and_says_why(workspace):
    root, dataset, _ = workspace
    flags = ("--set", "modalities=[audio]", "--set", "epochs=1", "--out", str(root / "audio"))
    trained = cli("-q", "train", str(dataset), *SETTINGS, *flags, features=str(root / "fs"))
    assert trained.exit_code == 0, trained.output
    episode, model = str(dataset / "loc-0"), ("--model", str(root / "audio"))
    result = cli("identify", episode, *model, "--json", features=str(root / "fs"))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["frames"] is None
    asked = cli("identify", episode, *model, "--gradcam", str(root / "cam.png"), features=str(root / "fs"))
    assert asked.exit_code == 1 and "as configured, cannot explain its decisions" in asked.stderr


def test_identify_errors(workspace):
    root, dataset, _ = workspace
    model = ("--model", str(root / "model"))
    gradcam = ("--gradcam", str(root / "x.png"), "--frame", "1")
    wrong = cli("identify", str(dataset / "loc-0"), *model, *gradcam, features=str(root / "fs"))
    assert wrong.exit_code == 1 and "frame 1 is not one the model sees" in wrong.stderr
    missing = CliRunner().invoke(main, ["identify", str(dataset / "loc-0"), "--model", str(root)])
    assert missing.exit_code == 1 and "not a saved model folder" in missing.stderr


def test_identify_is_inference_on_any_label_set(workspace):
    root, _, _ = workspace
    recording = make_episode("run-7", "failure", seed=3, n_frames=4)
    other = write_dataset(
        root / "real", [recording, make_episode("run-8", "success", seed=4)], classes=["success", "failure"]
    )
    result = cli("identify", str(other / "run-7"), "--model", str(root / "model"), "--json", features=str(root / "fs"))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["predicted"] in CLASSES


def test_help_everywhere():
    for command in ("train", "evaluate", "identify"):
        result = CliRunner().invoke(main, [command, "--help"])
        assert result.exit_code == 0 and "Usage" in result.stdout
