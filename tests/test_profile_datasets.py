"""Profiles changed from the command line (``--set``), FAILURE-layout folders as datasets, and optional specs."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from test_import_failure import failure_folder

from benchmark.datasets import resolve_dataset, unconfigured
from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec, apply_overrides, load_profile
from clue_ai.cli import main
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError

CROSS = {
    "name": "cross",
    "title": "Train on one dataset, test on another",
    "test_dataset": "real",
    "class_map": {"SAFE": "success", "*": "failure"},
    "optional": True,
    "variants": [{"label": "CLUE-AI"}],
}


def test_set_overrides_reach_into_the_profile_and_leave_the_rest() -> None:
    quick = load_profile("quick")
    changed = load_profile("quick", ["seeds=2", "params.clue-ai.epochs=5", "datasets.real=/data/failure"])
    assert changed.seeds == 2 and quick.seeds == 3
    assert changed.params["clue-ai"]["epochs"] == 5 and changed.params["clue-ai"]["hidden"] == 256
    assert changed.datasets["real"].path == "/data/failure" and changed.datasets["default"] == quick.datasets["default"]
    assert "--set seeds=2" in changed.origin
    assert load_profile("quick").params["clue-ai"]["epochs"] == quick.params["clue-ai"]["epochs"]  # nothing leaked


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("seeds", "expected KEY=VALUE"),
        ("seeds.=2", "expected KEY=VALUE"),
        ("test_size.x=1", "test_size is not a mapping"),
        ("datasets.real=[unclosed", "not valid YAML"),
    ],
)
def test_a_bad_override_is_one_clear_line(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        apply_overrides({"test_size": 0.5}, [override])


def test_an_override_the_profile_schema_refuses_names_the_option() -> None:
    with pytest.raises(ConfigError, match=r"with --set.*seeds"):
        load_profile("quick", ["seeds=many"])


def test_bench_commands_take_set() -> None:
    result = CliRunner().invoke(main, ["bench", "run", "--help"])
    assert result.exit_code == 0 and "--set" in result.output and "datasets.real=PATH" in result.output


def test_an_optional_spec_without_its_dataset_is_skipped_with_the_option_that_gives_it() -> None:
    spec = ExperimentSpec.model_validate(CROSS)
    reason = unconfigured(spec, load_profile("quick"))
    assert reason is not None and "--set datasets.real=PATH" in reason
    assert unconfigured(spec, load_profile("quick", ["datasets.real=/anywhere"])) is None
    required = ExperimentSpec.model_validate({**CROSS, "optional": False})
    assert unconfigured(required, load_profile("quick")) is None  # a required spec fails at planning instead


def test_a_failure_layout_folder_is_imported_once_and_never_overwritten(tmp_path: Path) -> None:
    raw = failure_folder(tmp_path / "raw", 6)
    spec = ExperimentSpec.model_validate(CROSS)
    options = BenchOptions(data_dir=tmp_path / "data", overrides=(f"datasets.real={raw}",))
    profile = options.loaded_profile()
    path = resolve_dataset(spec, profile, options, name="real")
    assert path == tmp_path / "data" / "imported" / "real"
    dataset = Dataset.open(path)
    assert dataset.classes == ["success", "failure"] and len(dataset.ids) == 6 and dataset.check() == []
    written = (path / "dataset.yaml").stat().st_mtime_ns
    assert resolve_dataset(spec, profile, options, name="real") == path  # found again, not re-imported
    assert (path / "dataset.yaml").stat().st_mtime_ns == written
    other = failure_folder(tmp_path / "other", 4)
    moved = BenchOptions(data_dir=tmp_path / "data", overrides=(f"datasets.real={other}",))
    with pytest.raises(ConfigError, match=r"holds an import of .*raw"):
        resolve_dataset(spec, moved.loaded_profile(), moved, name="real")
    assert (path / "dataset.yaml").stat().st_mtime_ns == written
