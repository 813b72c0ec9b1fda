"""A bad plugin disables itself only: a name two packages register, and a plugin whose code raises.

The plugins are real distributions to ``importlib.metadata``: a ``*.dist-info`` folder with its entry
points beside the module, in a folder put on ``sys.path`` (nothing in the registry is patched).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from clue_ai import doctor
from clue_ai.cli import main
from clue_ai.errors import ConfigError, MethodError
from clue_ai.methods import MethodContext, available_methods, get_method, method_errors, registry
from clue_ai.testing.scenes import CLASSES, make_scene_dataset
from tests.conftest import write_dataset

PLUGIN = '''
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from clue_ai.methods import Method


class Plugin(Method):
    """A plugin of the isolation tests."""

    name = "{name}"

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")

        temperature: float = Field(1.0, gt=0)

    def _fit(self, train, ctx):
        self.scale_ = self.params.{field}

    def _predict_proba(self, episodes, ctx):
        return np.full((len(episodes), len(ctx.classes)), 1 / len(ctx.classes))
'''
TYPO_LINE = PLUGIN.splitlines().index("        self.scale_ = self.params.{field}") + 1
FAST_IPCA = ["--method", "ipca-hmm", "--set", "audio_weight=0", "--set", "n_components=4"]
PREPROCESS = ["--set", "preprocess.sample_hz=1.0", "--set", "preprocess.max_frames=4", "--set",
              "preprocess.image_size=32", "--set", "preprocess.window_s=12.0"]  # fmt: skip


def install(site: Path, distribution: str, module: str, name: str, field: str = "temperature") -> None:
    """A distribution ``distribution`` whose module ``module`` registers a plugin as ``name``."""
    (site / f"{module}.py").write_text(PLUGIN.format(name=name, field=field))
    dist_info = site / f"{distribution.replace('-', '_')}-0.1.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {distribution}\nVersion: 0.1\n")
    (dist_info / "entry_points.txt").write_text(f"[clue_ai.methods]\n{name} = {module}:Plugin\n")


@pytest.fixture
def site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    folder = tmp_path / "site"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setattr(registry, "_warned", set())
    yield folder
    for module in ("twin_a", "twin_b", "typo_plugin"):
        sys.modules.pop(module, None)


@pytest.fixture
def twins(site: Path) -> Path:
    install(site, "twin-a", "twin_a", "twin")
    install(site, "twin-b", "twin_b", "twin")
    return site


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("isolation") / "scenes", make_scene_dataset(2, seed=0), CLASSES)


def cli(*args: str):
    return CliRunner().invoke(main, list(args))


def test_a_name_two_packages_register_is_disabled_with_one_warning(twins, caplog):
    with caplog.at_level(logging.WARNING, logger="clue_ai.methods"):
        assert "twin" not in available_methods()
        assert {"clue-ai", "ipca-hmm", "violet-lstm"} <= set(available_methods())
        with pytest.raises(ConfigError, match=r"'twin' is registered by twin-a 0.1 \(twin_a:Plugin\) and twin-b 0.1"):
            get_method("twin")
        assert get_method("ipca-hmm").name == "ipca-hmm"
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "twin-a" in warnings[0] and "twin-b" in warnings[0]


def test_every_other_method_still_trains_from_the_cli(twins, scenes, tmp_path):
    trained = cli("train", str(scenes), *FAST_IPCA, *PREPROCESS, "--out", str(tmp_path / "model"),
                  "--cache-dir", str(tmp_path / "fs"), "--json")  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert json.loads(trained.stdout)["method"] == "ipca-hmm"
    listed = cli("methods", "list", "--json")
    assert listed.exit_code == 0, listed.output
    infos = json.loads(listed.stdout)
    broken = [info for info in infos if info["name"] == "twin"]
    assert {info["entry_point"] for info in broken} == {"twin_a:Plugin", "twin_b:Plugin"}
    assert all("disabled until one is uninstalled" in info["error"] for info in broken)
    assert all("params" in info for info in infos if info["name"] != "twin")


def test_doctor_marks_exactly_the_broken_entries(twins, site):
    (site / "broken_plugin-0.1.dist-info").mkdir()
    (site / "broken_plugin-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: broken\nVersion: 0.1\n"
    )
    (site / "broken_plugin-0.1.dist-info" / "entry_points.txt").write_text("[clue_ai.methods]\nbad = nowhere:X\n")
    rows = doctor.registered_methods()
    broken = {(row["name"], row["entry_point"], row["distribution"]) for row in rows if not row["loads"]}
    assert broken == {
        ("twin", "twin_a:Plugin", "twin-a"),
        ("twin", "twin_b:Plugin", "twin-b"),
        ("bad", "nowhere:X", "broken"),
    }
    assert all(row["loads"] for row in rows if row["name"] in ("clue-ai", "ipca-hmm", "violet-lstm"))
    problems = doctor.problems({"backbones": [], "device": {}, "services": {}, "methods": rows})
    assert any(line.startswith("method twin (twin_a:Plugin): ") for line in problems)
    assert any(line.startswith("method bad (nowhere:X): method 'bad' (nowhere:X) failed to load") for line in problems)


def test_an_error_in_plugin_code_is_one_line_naming_the_method_file_and_line(site, scenes, tmp_path):
    install(site, "typo-plugin", "typo_plugin", "typo", field="temprature")
    args = ["train", str(scenes), "--method", "typo", *PREPROCESS, "--out", str(tmp_path / "m"),
            "--cache-dir", str(tmp_path / "fs")]  # fmt: skip
    plain = cli(*args)
    assert plain.exit_code == 1
    lines = plain.stderr.strip().splitlines()
    where = f"{site / 'typo_plugin.py'}:{TYPO_LINE}"
    assert lines[-1].startswith(f"error: method 'typo' failed at {where} (in _fit): AttributeError: "), lines[-1]
    assert "temprature" in lines[-1] and "--debug" in lines[-1]
    assert "Traceback" not in plain.stderr
    debug = cli("--debug", *args)
    assert debug.exit_code == 1
    assert "Traceback (most recent call last)" in debug.stderr and f'typo_plugin.py", line {TYPO_LINE}' in debug.stderr
    assert debug.stderr.strip().splitlines()[-1].startswith(f"error: method 'typo' failed at {where}")


def test_tune_names_the_method_file_and_line_of_a_failing_plugin(site, tmp_path):
    install(site, "typo-plugin", "typo_plugin", "typo", field="temprature")
    scenes = write_dataset(tmp_path / "scenes", make_scene_dataset(3, seed=0), CLASSES)  # 2 a class in 2 folds
    result = cli("tune", "--method", "typo", "--dataset", str(scenes), "--n-trials", "1", "--folds", "2",
                 "--storage", str(tmp_path / "journal.log"), "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}",
                 "--cache-dir", str(tmp_path / "fs"), *PREPROCESS)  # fmt: skip
    assert result.exit_code == 1 and "Traceback" not in result.stderr
    where = f"{site / 'typo_plugin.py'}:{TYPO_LINE}"
    assert result.stderr.strip().splitlines()[-1].startswith(f"error: method 'typo' failed at {where} (in _fit)")


def test_method_errors_locates_the_plugins_exception_and_lets_kept_and_suite_errors_through(site):
    install(site, "typo-plugin", "typo_plugin", "typo", field="temprature")
    method, train = get_method("typo")(), make_scene_dataset(1, seed=0)
    ctx = MethodContext(classes=CLASSES)
    with pytest.raises(MethodError) as located, method_errors(method):
        method.fit(train, ctx)
    assert (located.value.file, located.value.line) == (str(site / "typo_plugin.py"), TYPO_LINE)
    assert located.value.method == "typo" and isinstance(located.value.__cause__, AttributeError)
    with pytest.raises(AttributeError), method_errors(method, keep=(AttributeError,)):  # e.g. a tuner's prune
        method.fit(train, ctx)
    with pytest.raises(ConfigError, match="bad value"), method_errors(method):
        raise ConfigError("bad value")  # the suite's own errors already say what is wrong


def test_bench_run_names_the_method_file_and_line_of_a_failing_plugin(site, scenes, tmp_path):
    install(site, "typo-plugin", "typo_plugin", "typo", field="temprature")
    spec = tmp_path / "typo.yaml"
    spec.write_text(
        f"name: typo_spec\ntitle: a plugin with a typo\ndataset: {scenes}\nseeds: 1\nmethod: typo\n"
        "preprocess: {sample_hz: 1.0, max_frames: 4, image_size: 32, window_s: 12.0}\n"
        "variants:\n  - {label: typo}\noutputs:\n  - {kind: table, name: typo_spec, metrics: [f1]}\n"
    )
    result = cli("bench", "run", str(spec), "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}",
                 "--cache-dir", str(tmp_path / "fs"))  # fmt: skip
    assert result.exit_code == 1
    where = f"{site / 'typo_plugin.py'}:{TYPO_LINE}"
    failure = [line for line in result.output.splitlines() if "temprature" in line]
    assert failure and f"method 'typo' failed at {where} (in _fit): AttributeError" in failure[0], result.output


def test_a_located_error_crosses_a_process_pool_whole(site):
    import pickle

    install(site, "typo-plugin", "typo_plugin", "typo", field="temprature")
    method = get_method("typo")()
    with pytest.raises(MethodError) as located, method_errors(method):
        method.fit(make_scene_dataset(1, seed=0), MethodContext(classes=CLASSES))
    again = pickle.loads(pickle.dumps(located.value))
    assert str(again) == str(located.value) and (again.file, again.line) == (located.value.file, located.value.line)
