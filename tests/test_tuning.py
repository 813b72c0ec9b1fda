"""Tuning with Optuna: cross-validation inside the training split, pruning, shared studies, MLflow, export."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import optuna
import pytest
import yaml
from click.testing import CliRunner
from mlflow.tracking import MlflowClient

from benchmark.settings import TuneSettings
from benchmark.tuning import FixedAware, cross_validated_f1, open_storage, training_split, tune
from clue_ai.cli import main
from clue_ai.cli.model import parse_settings
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError
from clue_ai.methods import get_method, validate_params
from clue_ai.splits import stratified_split
from tests.conftest import make_episode, write_dataset

CLASSES = ["SAFE", "LOC", "OTA"]
FAST = {"modalities": ["audio", "proprio"], "epochs": 4, "batch_size": 4, "fusion_hidden": 16}


@pytest.fixture(scope="module")
def gripper_dataset(tmp_path_factory):
    """Eight episodes per class whose grip force level and sound loudness give the class away."""
    episodes = []
    for c, label in enumerate(CLASSES):
        for k in range(8):
            episode = make_episode(f"{label.lower()}-{k}", label, seed=10 * c + k, n_frames=3, sample_rate=4000)
            episode.proprio[:, 1] = 5.0 + 15.0 * c + np.random.default_rng(k).normal(0, 1, len(episode.proprio))
            episode.audio *= 0.2 + 2.0 * c
            episodes.append(episode)
    return write_dataset(tmp_path_factory.mktemp("tune") / "gripper", episodes, classes=CLASSES)


def settings_for(path, tmp_path, **overrides) -> TuneSettings:
    values = {
        "method": "clue-ai",
        "dataset": path,
        "n_trials": 3,
        "storage": str(tmp_path / "journal.log"),
        "study": "s",
        "overrides": dict(FAST),
        "preprocess": {"window_s": 3.0, "proprio_hz": 10.0},
        "folds": 2,
        "cache_dir": tmp_path / "cache",
        "tracking_uri": f"sqlite:///{tmp_path / 'mlflow.db'}",
    }
    values.update(overrides)
    return TuneSettings(**values)


def test_cross_validation_never_sees_the_test_split(gripper_dataset, tmp_path, monkeypatch):
    settings = settings_for(gripper_dataset, tmp_path)
    dataset = Dataset.open(gripper_dataset)
    train_ids, _ = training_split(settings, dataset)
    split = stratified_split(dataset.ids, dataset.labels, dataset.fingerprint, settings.seed, settings.test_size)
    assert set(train_ids) == set(split.train) and set(train_ids).isdisjoint(split.test)
    seen = []
    original = Dataset.load

    def spy(self, episode_id):
        seen.append(episode_id)
        return original(self, episode_id)

    monkeypatch.setattr(Dataset, "load", spy)
    value, folds = cross_validated_f1(settings, {**FAST, "lr": 3e-3}, dataset)
    assert set(seen) <= set(split.train) and not set(seen) & set(split.test)
    assert len(folds) == 2 and value == pytest.approx(np.mean(folds))
    assert value > 0.45  # above chance (1/3): the folds really train and score


def test_study_completes_logs_to_mlflow_and_exports(gripper_dataset, tmp_path, mlflow_server):
    export = tmp_path / "best.yaml"
    args = ["tune", "--method", "clue-ai", "--dataset", str(gripper_dataset), "--n-trials", "3", "--folds", "2"]
    args += ["--storage", str(tmp_path / "journal.log"), "--study", "small", "--tracking-uri", mlflow_server]
    args += ["--cache-dir", str(tmp_path / "cache"), "--export", str(export)]
    for key, value in {**FAST, "preprocess.window_s": 3.0}.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    result = CliRunner().invoke(main, ["--quiet", *args])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)  # stdout holds the JSON summary and nothing else
    assert summary["trials"] == 3 and summary["complete"] + summary.get("pruned", 0) == 3

    best, preprocess = parse_settings(export, ())  # as `clue-ai train --config` reads it
    assert {k: best[k] for k in FAST} == {**FAST, "modalities": FAST["modalities"]}
    assert set(summary["best_params"]) <= set(best) and preprocess == {"window_s": 3.0}  # the trials' preprocessing
    validate_params(get_method("clue-ai"), best)  # what `clue-ai train --config` and a spec accept
    trained = CliRunner().invoke(
        main,
        ["--quiet", "train", str(gripper_dataset), "--config", str(export),
         "--out", str(tmp_path / "model"), "--cache-dir", str(tmp_path / "cache")],
    )  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert json.loads((tmp_path / "model" / "method.json").read_text())["preprocess"]["window_s"] == 3.0

    client = MlflowClient(mlflow_server)
    experiment = client.get_experiment_by_name("tune-small")
    runs = client.search_runs([experiment.experiment_id], filter_string="tags.role = 'seed'")
    assert len(runs) == 3
    parents = {r.data.tags["mlflow.parentRunId"] for r in runs}
    assert len(parents) == 1 and client.get_run(parents.pop()).data.tags["role"] == "variant"
    assert any("cv_f1" in r.data.metrics for r in runs)


def test_restarted_study_continues(gripper_dataset, tmp_path):
    tune(settings_for(gripper_dataset, tmp_path, n_trials=1))
    study = tune(settings_for(gripper_dataset, tmp_path, n_trials=1))
    assert len(study.trials) == 2
    fixed_and_tunable = {"batch_size", "fusion_hidden"}  # in clue-ai's search space, fixed by FAST
    assert all(set(t.params) and not set(t.params) & fixed_and_tunable for t in study.trials)


def test_a_fixed_parameter_is_not_sampled():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    params = get_method("ipca-hmm").search_space(FixedAware(trial, {"audio_weight": 0.0}))
    assert params["audio_weight"] == 0.0 and set(trial.params) == {"n_components", "temperature"}


def test_two_processes_share_one_study(gripper_dataset, tmp_path, mlflow_server):
    """Two tuning workers on one journal file share the study (trials numbered once) and one MLflow server."""
    storage = tmp_path / "shared.log"
    command = [sys.executable, "-m", "clue_ai", "--quiet", "tune", "--method", "clue-ai"]
    command += ["--dataset", str(gripper_dataset), "--n-trials", "2", "--folds", "2", "--study", "shared"]
    command += ["--storage", str(storage), "--cache-dir", str(tmp_path / "cache")]
    command += ["--tracking-uri", mlflow_server]
    for key, value in {**FAST, "epochs": 2, "preprocess.window_s": 3.0}.items():
        command += ["--set", f"{key}={json.dumps(value)}"]
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    processes = [subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    outputs = [p.communicate(timeout=600) for p in processes]
    assert all(p.returncode == 0 for p in processes), [o[1].decode()[-2000:] for o in outputs]
    study = optuna.load_study(study_name="shared", storage=open_storage(str(storage)))
    assert sorted(t.number for t in study.trials) == [0, 1, 2, 3]
    # same --seed (the split), but each process samples with its own seed: no two trials alike
    assert len({json.dumps(t.params, sort_keys=True) for t in study.trials}) == 4
    assert len({t.user_attrs["sampler_seed"] for t in study.trials}) == 2


def test_a_clearly_bad_trial_is_pruned(gripper_dataset, tmp_path):
    settings = settings_for(gripper_dataset, tmp_path, n_trials=4, study="prune", overrides={**FAST, "epochs": 8})
    study = optuna.create_study(study_name="prune", storage=open_storage(settings.storage), direction="maximize")
    fixed = {"hidden": 128, "dropout": 0.1, "batch_size": 8, "fusion_hidden": 128}
    for _ in range(3):  # good trials establish the median per epoch
        study.enqueue_trial({"lr": 1e-3, **fixed})
    study.enqueue_trial({"lr": 1e-5, **fixed})  # a hundred times slower: learns next to nothing
    result = tune(settings)
    states = [t.state for t in result.trials]
    assert states[:3] == [optuna.trial.TrialState.COMPLETE] * 3
    assert states[3] == optuna.trial.TrialState.PRUNED


def test_bad_settings_fail_before_any_trial(gripper_dataset, tmp_path):
    with pytest.raises(ConfigError, match="unknown parameter"):
        tune(settings_for(gripper_dataset, tmp_path, overrides={"colour": 1}))
    with pytest.raises(ConfigError, match="cross-validation needs"):
        tune(settings_for(gripper_dataset, tmp_path, folds=9))
    with pytest.raises(ConfigError, match="unknown method"):
        tune(settings_for(gripper_dataset, tmp_path, method="nope"))
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump([1, 2]))
    with pytest.raises(ConfigError, match="must be a mapping"):
        parse_settings(tmp_path / "bad.yaml", ())
