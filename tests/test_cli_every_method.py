"""Every registered method from the command line: train, evaluate (same scores), identify, class maps."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.testing.scenes import CLASSES, make_scene_dataset
from tests.conftest import write_dataset

FAST = {
    "clue-ai": ["--set", "backbone=alexnet", "--set", "pretrained=random", "--set", "epochs=3", "--set", "hidden=16",
                "--set", "fusion_hidden=16", "--set", "batch_size=8", "--set", "lr=0.001"],
    "ipca-hmm": ["--set", "audio_weight=0", "--set", "n_components=8", "--set", "covariance_type=spherical"],
    "violet-lstm": ["--set", "epochs=5", "--set", "parse_size=32"],
    "fino-net": ["--set", "image_size=40", "--set", "channels=[8,16,16]", "--set", "dense=32",
                 "--set", "audio_filters=8", "--set", "audio_kernel=8", "--set", "epochs=3", "--set", "lr=0.003",
                 "--set", "batch_size=8"],
}  # fmt: skip
PREPROCESS = ["--set", "preprocess.sample_hz=1.0", "--set", "preprocess.max_frames=4",
              "--set", "preprocess.image_size=64", "--set", "preprocess.window_s=12.0"]  # fmt: skip


def cli(*args: str):
    return CliRunner().invoke(main, list(args))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("every-method")
    return root, write_dataset(root / "scenes", make_scene_dataset(3, seed=0), classes=CLASSES)


@pytest.mark.parametrize("method", sorted(FAST))
def test_train_then_evaluate_prints_the_same_f1(scenes, method):
    root, dataset = scenes
    model, features = root / f"model-{method}", str(root / "fs")
    trained = cli("train", str(dataset), "--method", method, *FAST[method], *PREPROCESS, "--out", str(model),
                  "--cache-dir", features, "--json")  # fmt: skip
    assert trained.exit_code == 0, trained.output
    train_f1 = json.loads(trained.stdout)["scores"]["f1"]
    evaluated = cli("evaluate", str(model), str(dataset), "--json", "--cache-dir", features)
    assert evaluated.exit_code == 0, evaluated.output
    report = json.loads(evaluated.stdout)
    assert report["method"] == method and report["episodes"] == 7 and report["scores"]["f1"] == train_f1
    identified = cli("identify", str(dataset / "fca-1"), "--model", str(model), "--cache-dir", features, "--json")
    assert identified.exit_code == 0, identified.output
    answer = json.loads(identified.stdout)
    assert answer["predicted"] in CLASSES and answer["method"] == method
    assert (answer["frames"] is not None) == (method == "clue-ai")  # only CLUE-AI explains (attention, Grad-CAM)


def test_a_method_without_explanations_says_so(scenes):
    root, dataset = scenes
    model = root / "model-ipca-hmm"
    if not model.exists():
        pytest.skip("needs the ipca-hmm model trained above")
    result = cli("identify", str(dataset / "fca-1"), "--model", str(model), "--gradcam", str(root / "x.png"))
    assert result.exit_code == 1 and "cannot explain its decisions" in result.stderr
    text = cli("identify", str(dataset / "fca-1"), "--model", str(model), "--cache-dir", str(root / "fs"))
    assert text.exit_code == 0 and "gives no per-frame explanation" in text.stdout


def test_evaluate_with_a_class_map_on_another_label_set(scenes):
    root, _ = scenes
    model = root / "model-violet-lstm"
    if not model.exists():
        pytest.skip("needs the violet-lstm model trained above")
    relabelled = [e for e in make_scene_dataset(1, seed=500)]
    for episode in relabelled:
        episode.label = "success" if episode.label == "SAFE" else "failure"
    other = write_dataset(root / "binary", relabelled, classes=["success", "failure"])
    result = cli("evaluate", str(model), str(other), "--class-map", "SAFE=success,*=failure", "--json",
                 "--cache-dir", str(root / "fs"))  # fmt: skip
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["episodes"] == 7 and report["scores"]["classes"] == ["success", "failure"]
    unmapped = cli("evaluate", str(model), str(other), "--cache-dir", str(root / "fs"))
    assert unmapped.exit_code == 1 and "give a class map" in unmapped.stderr
    partial = cli("evaluate", str(model), str(other), "--class-map", "SAFE=success", "--cache-dir", str(root / "fs"))
    assert partial.exit_code == 1 and "*=TARGET" in partial.stderr
