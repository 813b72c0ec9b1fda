"""Hyperparameter tuning with Optuna, scored by cross-validation inside the training split.

* **What is tuned.** The method's ``search_space(trial)`` suggests parameter overrides; fixed
  overrides (``--set``) are applied on top and never tuned: a suggestion of a fixed parameter gets its
  value without sampling (:class:`FixedAware`), so trials list only what was sampled.
* **The objective.** For the seed's stratified train/test split (:mod:`clue_ai.splits`, the same
  split every benchmark run uses), a stratified ``folds``-fold cross-validation of the *training*
  episodes only (scikit-learn's ``StratifiedKFold``, seeded): the mean weighted F1 over the folds.
  The test split is never seen while tuning.
* **Pruning.** A median pruner. Iterative methods publish one value per epoch through
  ``ctx.report`` — for CLUE-AI the weighted F1 on the fold's held-out episodes, handed to it as
  ``ctx.validation``. Only the first fold reports, so every trial's steps are comparable epochs.
* **Storage.** A local Optuna journal file by default (safe for several processes on one host);
  an RDB URL (``postgresql://…``, ``sqlite:///…``) for many machines, its tables created once under
  :func:`benchmark.tracking.database_lock` and with Optuna's heartbeat, so that a killed worker's
  trial is marked failed instead of staying RUNNING. A study with the same name is loaded and
  continued, so an interrupted study restarted with the same command goes on.
* **Sampler seed.** Each process seeds its TPE sampler with its own seed (``--sampler-seed``, default
  a fresh random one, recorded on every trial), never with the split seed: workers seeded alike
  would propose the same parameters.
* **MLflow.** A parent run per study (experiment ``tune-<study>``) and, through a small callback
  of our own, a nested run per finished trial (complete, pruned or failed) with its parameters,
  value, per-fold scores and state.
"""

from __future__ import annotations

import logging
import secrets
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml
from optuna.storages import JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend
from optuna.trial import FrozenTrial, TrialState
from sklearn.model_selection import StratifiedKFold

from benchmark.settings import TuneSettings
from benchmark.tracking import RunStore, database_lock, resolve_tracking_uri
from clue_ai import atomic
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError
from clue_ai.features import open_store
from clue_ai.methods import get_method, validate_params
from clue_ai.methods.errors import method_errors
from clue_ai.owned import file_in_the_way
from clue_ai.pipeline import Pipeline
from clue_ai.preprocess import PreprocessConfig
from clue_ai.splits import dataset_split

log = logging.getLogger("clue_ai.tune")
# Optuna prints through its own stderr handler, past the CLI's logging set-up (and --quiet): through the root's
# instead, and, like the other chatty libraries (clue_ai.cli.common.QUIET_LIBRARIES), only its errors (a failed
# trial's traceback is the suite's to report, as one line)
optuna.logging.disable_default_handler()
optuna.logging.enable_propagation()
optuna.logging.set_verbosity(optuna.logging.ERROR)
DEFAULT_JOURNAL = "optuna-journal.log"
HEARTBEAT_S = 60  # an RDB trial whose worker has not beaten for GRACE_S is marked failed by the next worker
GRACE_S = 180


def open_storage(storage: str | None, workdir: Path = Path(".")) -> RDBStorage | JournalStorage:
    """An RDB URL (tables created once, under a lock), otherwise a journal file (``storage`` as its path,
    default in ``workdir``)."""
    if storage and "://" in storage:
        from sqlalchemy.exc import SQLAlchemyError

        try:
            with database_lock(storage), warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # the heartbeat's: nothing to do
                return RDBStorage(storage, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S)
        except SQLAlchemyError as error:  # an unknown dialect, an unreachable server
            raise ConfigError(f"--storage {storage!r}: not a database Optuna can open ({error})") from error
    path = Path(storage) if storage else workdir / DEFAULT_JOURNAL
    if path.is_dir() or file_in_the_way(path) is not None:
        raise ConfigError(f"--storage {path}: a journal file is written there, and that is a folder or below a file")
    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path)))


class MlflowTrialLogger:
    """Optuna callback: one nested MLflow run per finished trial under the study's parent run.

    Written here because Optuna's own MLflowCallback is deprecated; it uses the suite's explicit
    :class:`~benchmark.tracking.RunStore` so the tracking URI is never implicit.
    """

    def __init__(self, run_store: RunStore, study_name: str, tags: Mapping[str, str]):
        self.run_store = run_store
        self.experiment_id = run_store.experiment_id(f"tune-{study_name}")
        self.parent_id = run_store.parent_run_id(self.experiment_id, study_name, f"study {study_name}", tags)

    def __call__(self, study: optuna.Study, trial: FrozenTrial) -> None:
        tags = {
            "trial": str(trial.number),
            "state": trial.state.name,
            "config_hash": f"{study.study_name}:{trial.number}",
            "sampler_seed": str(trial.user_attrs.get("sampler_seed")),
        }
        with self.run_store.child_run(self.experiment_id, self.parent_id, f"trial {trial.number}", tags) as run_id:
            metrics = {f"fold_{k}_f1": v for k, v in trial.user_attrs.get("fold_f1", {}).items()}
            if trial.value is not None:
                metrics["cv_f1"] = trial.value
            metrics.update({f"epoch_value_{step}": v for step, v in trial.intermediate_values.items()})
            params = {k: str(v) for k, v in trial.params.items()}
            self.run_store.log(run_id, params=params, metrics=metrics)


def training_split(settings: TuneSettings, dataset: Dataset) -> tuple[list[str], list[str]]:
    """The seed's training episodes (ids, labels), checked to be enough for the cross-validation."""
    train_ids = list(dataset_split(dataset, settings.seed, settings.test_size).train)
    labels = [dataset.meta(i).label for i in train_ids]
    smallest = min(labels.count(c) for c in set(labels))
    if settings.folds < 2 or smallest < settings.folds:
        raise ConfigError(
            f"{settings.folds}-fold cross-validation needs at least 2 folds and {settings.folds} training episodes "
            f"per class; the smallest class has {smallest}"
        )
    return train_ids, labels


def cross_validated_f1(
    settings: TuneSettings, params: Mapping[str, Any], dataset: Dataset, trial: optuna.Trial | None = None
) -> tuple[float, list[float]]:
    """Mean weighted F1 of a stratified k-fold CV over the seed's training split (test split unseen).

    Each fold goes through the run pipeline (:class:`clue_ai.pipeline.Pipeline`): fit on the fold's
    training episodes, evaluate on its held-out ones (clean), exactly as a benchmark run would.
    """
    method_cls = get_method(settings.method)
    train_ids, labels = training_split(settings, dataset)
    store = open_store(settings)
    pipeline = Pipeline(dataset, store, settings.device, PreprocessConfig(**(settings.preprocess or {})), logger=log)
    folds = StratifiedKFold(n_splits=settings.folds, shuffle=True, random_state=settings.seed)
    scores = []
    for k, (fit_idx, val_idx) in enumerate(folds.split(train_ids, labels)):
        fit_eps = pipeline.load([train_ids[i] for i in fit_idx])
        val_eps = pipeline.load([train_ids[i] for i in val_idx])

        def report(step: int, value: float) -> None:
            trial.report(value, step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned at epoch {step} (value {value:.3f})")

        method = method_cls(params)
        with method_errors(method, keep=(optuna.TrialPruned,)):  # a plugin's bug: one line naming its code
            pipeline.fit(method, fit_eps, settings.seed, val_eps, report if trial is not None and k == 0 else None)
            (evaluation,) = pipeline.evaluate(method, val_eps, settings.seed)
        scores.append(evaluation.scores.f1)
    return float(np.mean(scores)), scores


class FixedAware:
    """An Optuna trial that answers a fixed parameter's suggestion with its value instead of sampling it, so
    a ``--set`` parameter is neither drawn nor listed among the trial's sampled parameters."""

    def __init__(self, trial: optuna.Trial, fixed: Mapping[str, Any]):
        self._trial, self._fixed = trial, fixed

    def _suggest(self, kind: str, name: str, *args: Any, **kwargs: Any) -> Any:
        if name in self._fixed:
            return self._fixed[name]
        return getattr(self._trial, kind)(name, *args, **kwargs)

    def suggest_float(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return self._suggest("suggest_float", name, *args, **kwargs)

    def suggest_int(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return self._suggest("suggest_int", name, *args, **kwargs)

    def suggest_categorical(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return self._suggest("suggest_categorical", name, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:  # report, should_prune, number, ...: the trial's own
        return getattr(self._trial, name)


def tune(settings: TuneSettings, tags: Mapping[str, str] | None = None) -> optuna.Study:
    """Run (or continue) the study; every trial is logged to MLflow."""
    method_cls = get_method(settings.method)
    validate_params(method_cls, settings.overrides or {})  # fail before any trial on a bad --set
    dataset = Dataset.open(settings.dataset)
    training_split(settings, dataset)  # fail before any trial when the folds cannot be made
    sampler_seed = settings.sampler_seed if settings.sampler_seed is not None else secrets.randbits(32)
    study = optuna.create_study(
        study_name=settings.study_name,
        storage=open_storage(settings.storage),
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=sampler_seed),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=1),
        load_if_exists=True,
    )
    study.set_user_attr("method", settings.method)
    study.set_user_attr("dataset_fingerprint", dataset.fingerprint)
    run_tags = {**(tags or {}), "method": settings.method, "dataset_fingerprint": dataset.fingerprint}
    callbacks = [
        MlflowTrialLogger(RunStore(resolve_tracking_uri(settings.tracking_uri)), settings.study_name, run_tags)
    ]

    def objective(trial: optuna.Trial) -> float:
        fixed = settings.overrides or {}
        params = {**method_cls.search_space(FixedAware(trial, fixed)), **fixed}
        validate_params(method_cls, params)
        trial.set_user_attr("sampler_seed", sampler_seed)
        value, folds = cross_validated_f1(settings, params, dataset, trial)
        trial.set_user_attr("fold_f1", {str(k): v for k, v in enumerate(folds)})
        return value

    study.optimize(
        objective,
        n_trials=settings.n_trials,
        timeout=settings.timeout,
        callbacks=callbacks,
        catch=(ConfigError,),
    )
    return study


def best_overrides(study: optuna.Study, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The best trial's parameters plus the fixed overrides: what a spec variant or ``clue-ai train`` takes."""
    completed = [t for t in study.trials if t.state == TrialState.COMPLETE]
    if not completed:
        raise ConfigError(f"study {study.study_name!r} has no completed trial yet")
    return {**study.best_trial.params, **overrides}


def export_best(
    study: optuna.Study, overrides: Mapping[str, Any], path: Path, preprocess: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Write the best parameters as a flat YAML of overrides, with the study's fixed ``preprocess:`` settings beside
    them: what ``clue-ai train --config`` reads, so a model trained from it sees the data as the trials did."""
    best = best_overrides(study, overrides) | ({"preprocess": dict(preprocess)} if preprocess else {})
    header = (
        f"# best of study {study.study_name!r} ({study.user_attrs.get('method')}), trial {study.best_trial.number}, "
        f"cross-validated weighted F1 {study.best_value:.4f}\n"
    )
    atomic.write_text(path, header + yaml.safe_dump(best, sort_keys=True))
    return best


def describe(study: optuna.Study) -> dict[str, Any]:
    states = [t.state.name for t in study.trials]
    summary: dict[str, Any] = {"study": study.study_name, "trials": len(states)}
    summary.update({s.lower(): states.count(s) for s in sorted(set(states))})
    if any(t.state == TrialState.COMPLETE for t in study.trials):
        summary.update({"best_value": study.best_value, "best_params": study.best_trial.params})
    return summary


__all__ = [
    "DEFAULT_JOURNAL",
    "FixedAware",
    "MlflowTrialLogger",
    "TuneSettings",
    "best_overrides",
    "cross_validated_f1",
    "describe",
    "export_best",
    "open_storage",
    "training_split",
    "tune",
]
