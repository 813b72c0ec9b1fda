"""An outside package registers a method through its own ``pyproject.toml``, exactly as the docs say.

The package is the worked example of ``docs/add-a-baseline.md``, taken from that page, built and
installed with pip into a throwaway folder that is put on the path: nothing in the registry is
patched. (The test that runs a plugin through the benchmark runner comes with the runner.)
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
from click.testing import CliRunner
from synthetic_scenes import CLASSES, make_scene_dataset

from clue_ai.cli import main
from clue_ai.data import DatasetWriter
from clue_ai.errors import ConfigError
from clue_ai.methods import Method, MethodContext, available_methods, get_method, make_method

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
