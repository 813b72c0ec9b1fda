"""An outside package registers a method through its own ``pyproject.toml``, exactly as the docs say.

The package is the worked example of ``docs/add-a-baseline.md``, taken from that page, built and
installed with pip into a throwaway folder that is put on the path: nothing in the registry is
patched; the plugin then runs through the benchmark runner like any built-in method.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.data import DatasetWriter
from clue_ai.errors import ConfigError
from clue_ai.methods import Method, MethodContext, available_methods, get_method, make_method
from clue_ai.testing import check_method
from clue_ai.testing.scenes import CLASSES, make_scene_dataset

DOC = Path(__file__).parents[1] / "docs" / "add-a-baseline.md"
NAME = "gripper-centroid"


def doc_blocks() -> list[tuple[str, str]]:
    """(language, code) of every fenced block of the page, in order."""
    return re.findall(r"```(\w+)\n(.*?)```", DOC.read_text(), flags=re.DOTALL)


def doc_file(name: str) -> str:
    """The block that starts with the comment ``# name`` (the page's files)."""
    for _, code in doc_blocks():
        if code.startswith(f"# {name}\n"):
            return code
    raise AssertionError(f"{DOC} has no block for {name}")


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example package, pip-installed (no deps, no isolation) into a fresh folder."""
    source = tmp_path_factory.mktemp("clue-ai-gripper-centroid")
    (source / "gripper_centroid.py").write_text(doc_file("gripper_centroid.py"))
    (source / "pyproject.toml").write_text(doc_file("pyproject.toml"))
    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q", "--target", target, source],
        check=True,
        capture_output=True,
        cwd=source,
    )
    assert list(target.glob("clue_ai_gripper_centroid-*.dist-info"))
    return target


@pytest.fixture
def on_path(plugin_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.syspath_prepend(str(plugin_path))
    yield plugin_path
    sys.modules.pop("gripper_centroid", None)


def test_not_registered_until_installed():
    assert NAME not in available_methods()


def test_found_through_the_registry_and_learns(on_path: Path):
    assert NAME in available_methods()
    cls = get_method(NAME)
    assert issubclass(cls, Method) and cls.__module__ == "gripper_centroid"
    assert Path(sys.modules["gripper_centroid"].__file__).is_relative_to(on_path)
    train, test = make_scene_dataset(3, seed=0), make_scene_dataset(2, seed=100)
    ctx = MethodContext(classes=CLASSES, seed=0)
    method = make_method(NAME, {"temperature": 0.5})
    method.fit(train, ctx)
    proba = method.predict_proba(test, ctx)
    assert proba.shape == (len(test), len(CLASSES))
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    accuracy = np.mean([p == e.label for p, e in zip(method.predict(test, ctx), test, strict=True)])
    assert accuracy > 2 / len(CLASSES), f"accuracy {accuracy:.2f}"
    with pytest.raises(ConfigError, match="valid parameters: temperature"):
        make_method(NAME, {"temp": 1.0})


def test_the_example_passes_the_contract_check(on_path: Path, tmp_path: Path):
    check_method(NAME, {"temperature": 0.5}, workdir=tmp_path)


def test_python_example_of_the_docs_runs(on_path: Path, tmp_path: Path):
    writer = DatasetWriter(tmp_path / "data", name="plugin-test", classes=CLASSES)
    for episode in make_scene_dataset(3, seed=0):
        writer.write(dataclasses.replace(episode, frames=None, frame_times=None, audio=None, sample_rate=None))
    writer.finalize()
    example = next(code for lang, code in doc_blocks() if lang == "python" and "Dataset.open" in code)
    namespace: dict = {}
    exec(example.replace("data/sim-quick", str(tmp_path / "data")), namespace)  # the page's code, as written
    assert namespace["proba"].shape == (len(namespace["test"]), len(CLASSES))
    assert set(namespace["predicted"]) <= set(CLASSES)


def test_the_scikit_learn_example_passes_the_contract_check(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The page's second method: a scikit-learn estimator on cached MFCCs, its columns put in order by align_proba."""
    (tmp_path / "mfcc_logistic.py").write_text(doc_file("mfcc_logistic.py"))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        from mfcc_logistic import MfccLogistic

        check_method(MfccLogistic, workdir=tmp_path / "check")
    finally:
        sys.modules.pop("mfcc_logistic", None)


def test_command_line_walkthrough_runs_as_written(plugin_path: Path, tmp_path: Path):
    """The page's train / evaluate / identify lines, in a folder holding data/sim-quick (episodes ep0000...)."""
    episodes = [dataclasses.replace(e, id=f"ep{n:04d}") for n, e in enumerate(make_scene_dataset(3, seed=0))]
    writer = DatasetWriter(tmp_path / "data" / "sim-quick", name="sim-quick", classes=CLASSES)
    for episode in episodes:
        writer.write(episode)
    writer.finalize()
    walkthrough = next(code for lang, code in doc_blocks() if lang == "console" and "clue-ai train" in code)
    lines = [line.removeprefix("$ ") for line in walkthrough.splitlines() if line.startswith("$ ")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")])}
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    for line in lines:
        done = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", line], cwd=tmp_path, env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, f"{line}\n{done.stdout}{done.stderr}"
    assert (tmp_path / "models" / "centroid").is_dir() and "ep0000" in done.stdout


def test_listed_by_the_cli_in_a_fresh_process(plugin_path: Path):
    executable = shutil.which("clue-ai")
    assert executable, "the clue-ai console script is not installed"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")])}
    listed = subprocess.run([executable, "methods", "list", "--json"], capture_output=True, text=True, env=env)
    assert listed.returncode == 0, listed.stderr
    infos = {info["name"]: info for info in json.loads(listed.stdout)}
    assert infos[NAME]["class"] == "gripper_centroid:GripperCentroid"
    assert infos[NAME]["params"] == [
        {
            "name": "temperature",
            "type": "float",
            "default": 1.0,
            "description": "softmax temperature on negative distances",
        }
    ]
    assert {"ipca-hmm", "violet-lstm"} <= set(infos)


def test_shown_by_the_cli(on_path: Path):
    shown = CliRunner().invoke(main, ["methods", "show", NAME])
    assert shown.exit_code == 0, shown.output
    assert "Nearest class centroid" in shown.output and "temperature" in shown.output


def test_runs_through_the_benchmark_runner(plugin_path: Path, tmp_path: Path, mlflow_server: str):
    """A spec naming the plugin runs in a fresh ``clue-ai`` process and lands in MLflow like any method."""
    from mlflow.tracking import MlflowClient

    writer = DatasetWriter(tmp_path / "data" / "scenes", name="plugin-bench", classes=CLASSES)
    for episode in make_scene_dataset(3, seed=0):
        writer.write(episode)
    writer.finalize()
    (tmp_path / "profile.yaml").write_text(yaml.safe_dump({"seeds": 2, "datasets": {"scenes": {"path": "scenes"}}}))
    spec = {
        "name": "plugin_bench",
        "title": "A plugin through the runner",
        "dataset": "scenes",
        "seeds": 2,
        "test_size": 0.34,
        "method": NAME,
        "variants": [{"label": "centroid", "params": {"temperature": 0.5}}],
        "outputs": [{"kind": "table", "name": "plugin_bench"}],
    }
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")])}
    command = [shutil.which("clue-ai") or "clue-ai", "--quiet", "bench", "run", str(tmp_path / "spec.yaml")]
    command += ["--profile", str(tmp_path / "profile.yaml"), "--tracking-uri", mlflow_server]
    command += ["--data-dir", str(tmp_path / "data"), "--cache-dir", str(tmp_path / "cache")]
    result = subprocess.run(command, capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "2 runs planned, 0 already recorded, 0 copied from other specs, 2 executed, 0 failed" in result.stdout
    client = MlflowClient(mlflow_server)
    experiment = client.get_experiment_by_name("plugin_bench")
    runs = client.search_runs([experiment.experiment_id], filter_string="tags.role = 'seed'")
    assert len(runs) == 2 and {r.data.tags["method"] for r in runs} == {NAME}
    assert all(r.info.status == "FINISHED" and 0 <= r.data.metrics["f1"] <= 1 for r in runs)
