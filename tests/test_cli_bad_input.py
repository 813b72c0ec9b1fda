"""Bad command lines fail early and say what to fix: a usage error (exit 2) or one line naming the file or option
(exit 1), before any work, never a library's traceback after it, and nothing already written is replaced."""

from __future__ import annotations

import logging

import pytest
from click.testing import CliRunner

from clue_ai.cli import main


def cli(*args: str):
    return CliRunner().invoke(main, list(args))


def failed(result, code: int, message: str) -> bool:
    """Exited ``code`` with ``message`` in its output and no traceback."""
    output = result.output + (result.stderr if code == 1 else "")
    return result.exit_code == code and message in output and "Traceback" not in output


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "a_file"
    path.write_text("not a folder")
    return path


def test_render_refuses_a_store_that_is_not_there_and_creates_none(tmp_path):
    store = tmp_path / "typo" / "mlflow.db"
    result = cli(
        "bench", "render", "comparative", "--out", str(tmp_path / "rep"), "--tracking-uri", f"sqlite:///{store}"
    )
    assert failed(result, 1, f"no MLflow store at {store}")
    assert not store.parent.exists() and not (tmp_path / "rep").exists()


def test_render_does_not_replace_a_report_with_the_empty_tables_of_a_store_without_its_runs(tmp_path):
    from benchmark.tracking import RunStore

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    RunStore(uri).experiment_id("comparative")  # a store, without a finished run
    report = tmp_path / "rep"
    (report / "tables").mkdir(parents=True)
    (report / "tables" / "comparative.csv").write_text("the finished table")
    result = cli("bench", "render", "comparative", "--out", str(report), "--tracking-uri", uri)
    assert failed(result, 1, "has no finished runs of profile 'quick' for comparative: nothing rendered")
    assert (report / "tables" / "comparative.csv").read_text() == "the finished table"
    assert sorted(p.name for p in report.rglob("*")) == ["comparative.csv", "tables"]


def test_an_unknown_tracking_scheme_is_named(tmp_path):
    result = cli("bench", "render", "comparative", "--out", str(tmp_path / "rep"), "--tracking-uri", "garbage://x")
    assert failed(result, 1, "--tracking-uri 'garbage://x':")


def test_a_required_option_is_required():
    assert failed(cli("tune", "--method", "clue-ai", "--n-trials", "1"), 2, "Missing option '--dataset'")


@pytest.mark.parametrize(
    "args",
    [
        ["tune", "--method", "ipca-hmm", "--dataset", "ds", "--n-trials", "0"],
        ["tune", "--method", "ipca-hmm", "--dataset", "ds", "--timeout", "-5"],
        ["doctor", "--timeout", "-1"],
        ["tune", "--method", "ipca-hmm", "--dataset", "ds", "--sampler-seed", "seven"],  # reached TPE as a string
    ],
)
def test_counts_durations_and_seeds_are_numbers_and_positive(args):
    assert failed(cli(*args), 2, "Invalid value for '--")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "ds", "--out", "{file}/model"], "a_file is a file, so no folder can be written below it"),
        (["dataset", "audit", "ds", "--out", "{file}"], "is a file"),
        (["dataset", "preview", "ds", "--out", "{tmp}/sheet.txt"], "sheet.txt must end in .png"),
        (["identify", "ds/e1", "--model", "m", "--gradcam", "{tmp}/cam.txt"], "cam.txt must end in .png"),
        (["tune", "--method", "ipca-hmm", "--dataset", "ds", "--export", "{file}/best.yaml"], "a_file is a file"),
        (["bench", "render", "--out", "{file}"], "is a file"),
        (["bench", "compare", "a", "b", "--out", "{tmp}"], "is a directory"),
        (["bench", "pool", "a", "b", "--out", "{file}/pooled.md"], "a_file is a file"),
    ],
)
def test_an_output_that_cannot_be_written_is_a_usage_error_before_any_work(args, message, tmp_path, a_file):
    filled = [arg.format(file=a_file, tmp=tmp_path) for arg in args]
    assert failed(cli(*filled), 2, message)


def test_a_model_is_not_saved_into_a_folder_that_holds_something_else(small_dataset):
    result = cli("train", str(small_dataset), "--method", "ipca-hmm", "--out", str(small_dataset))
    assert failed(result, 1, "holds files but no method.json: it is not a model folder")
    assert not (small_dataset / "method.json").exists()


def test_a_file_given_as_a_dataset_folder_is_called_a_file(a_file):
    assert failed(cli("dataset", "info", str(a_file)), 1, "is a file, not a dataset folder")


def test_verifying_a_folder_that_is_not_a_feature_store_is_refused(tmp_path):
    assert failed(cli("cache", "verify", "--cache", str(tmp_path)), 1, "no feature store at")


def test_a_report_is_not_compared_with_itself(tmp_path):
    assert failed(cli("bench", "compare", str(tmp_path), str(tmp_path)), 1, "named twice")


def test_a_device_torch_does_not_know_is_refused_before_any_run(tmp_path):
    result = cli(
        "bench", "run", "comparative", "--device", "nosuchdevice", "--data-dir", str(tmp_path), "--no-simulate"
    )
    assert failed(result, 1, "--device 'nosuchdevice' is not a torch device")


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"\x00\x01\xff\xfe", "not a UTF-8 text file, so not a spec file"), (None, "a folder, not a spec file")],
)
def test_an_unreadable_spec_file_is_named(tmp_path, content, message):
    path = tmp_path / "spec.yaml"
    path.mkdir() if content is None else path.write_bytes(content)
    assert failed(cli("bench", "validate", str(path)), 1, message)


def test_a_yaml_syntax_error_is_one_line(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text("variants: [unclosed\n")
    result = cli("bench", "validate", str(path))
    assert failed(result, 1, "invalid YAML in the spec file") and len(result.stderr.strip().splitlines()) == 1


def test_a_profile_that_names_an_unknown_method_is_refused(tmp_path):
    profile = tmp_path / "profile.yaml"
    profile.write_text("seeds: 1\nparams:\n  clueai: {epochs: 5}\n")
    result = cli("bench", "validate", "audio_kernels", "--profile", str(profile))
    assert failed(result, 1, "unknown method(s) ['clueai']")


def test_a_bad_optuna_storage_is_named(tmp_path):
    from benchmark.tuning import open_storage
    from clue_ai.errors import ConfigError

    with pytest.raises(ConfigError, match="--storage 'garbage://x'"):
        open_storage("garbage://x")
    with pytest.raises(ConfigError, match="a journal file is written there"):
        open_storage(str(tmp_path))


def test_optuna_logs_through_the_suites_logging(capsys):
    """Optuna's own stderr handler would print past ``--quiet`` ("A new study created ...")."""
    import optuna

    import benchmark.tuning  # noqa: F401 (sets Optuna's logging up)
    from clue_ai.cli.common import configure_logging

    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    configure_logging(quiet=True)
    try:
        optuna.create_study()
        assert capsys.readouterr().err == ""
    finally:
        root.handlers[:], root.level = handlers, level


def test_a_number_given_as_true_is_refused(small_dataset, tmp_path):
    flag = ("--set", "n_components=true")
    result = cli("train", str(small_dataset), "--method", "ipca-hmm", *flag, "--out", str(tmp_path / "m"))
    assert failed(result, 1, "['n_components'] take numbers, not true/false")


def test_identify_given_a_dataset_asks_for_one_of_its_episodes(small_dataset, tmp_path):
    from clue_ai.methods import make_method
    from clue_ai.testing import make_scene_dataset

    method = make_method("ipca-hmm", {"audio_weight": 0.0, "n_components": 2, "covariance_type": "spherical"})
    model = tmp_path / "model"
    method.fit(make_scene_dataset(2, seed=0), _context()).save(model)
    result = cli("identify", str(small_dataset), "--model", str(model))
    assert failed(result, 1, "is a dataset, not one of its episodes: give DATASET/EPISODE")


def _context():
    from clue_ai.methods import MethodContext
    from clue_ai.testing import PREPROCESS
    from clue_ai.testing.scenes import CLASSES

    return MethodContext(classes=list(CLASSES), preprocess=PREPROCESS)


def test_a_labels_folder_is_called_a_folder(tmp_path):
    (tmp_path / "ep1").mkdir()
    result = cli("import", "folder", str(tmp_path), "--labels", str(tmp_path / "ep1"), "--out", str(tmp_path / "out"))
    assert failed(result, 1, "a folder, not a CSV file")


def test_doctor_names_a_tracking_scheme_and_a_data_folder_it_cannot_use(a_file):
    result = cli("doctor", "--tracking-uri", "garbage://x", "--data-dir", str(a_file))
    assert "problem: tracking URI garbage://x: MLflow keeps no runs in a 'garbage' store" in result.output
    assert f"problem: data folder {a_file} is a file" in result.output
