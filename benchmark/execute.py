"""Executing one run: the run pipeline (:mod:`clue_ai.pipeline`) on a planned run, recorded in MLflow.

This is the unit of work the local process pool or a Dask cluster runs: one run, or a variant's seeds that
a profile's ``fit_together`` fits as one batch (each still recorded as its own run). It knows the
:class:`~clue_ai.methods.Method` interface and the pipeline only, never a method's internals or the
renderer. What a run records (the renderer reads nothing else):

* metrics: ``fit_seconds``, ``extract_seconds``, ``train_seconds`` (fit minus extraction, what the
  paper's time table measures), ``train_seconds_per_epoch`` when the method has epochs
  (:attr:`~clue_ai.methods.Method.epochs`),
  ``test_seconds`` (clean ``predict_proba``, extraction excluded), the clean test scores, and the
  scores at every noise level under ``noise_<p>/<metric>``; in a ``task: detection`` spec also its
  detection metrics (:func:`benchmark.records.detection_metrics`, from the run's ``predictions.csv``:
  ``detection_<metric>`` and ``noise_<p>/detection_<metric>``);
* artifacts: ``predictions.csv`` (every test episode at every noise level: label, prediction,
  probabilities — enough to redo any statistic), ``confusion.json`` (clean test set) and, for a
  Grad-CAM spec, ``gradcam.npz``/``gradcam.json``;
* tags: the run's identity (config and variant hash, spec, variant, seed, seeds planned, profile,
  dataset fingerprint, test noise levels), how many seeds were fitted together (``fitted_together``:
  its timings are then its share of the batch) and the weights' provenance.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from benchmark.datasets import open_checked
from benchmark.memory import release_freed_heap
from benchmark.plan import RunConfig
from benchmark.records import detection_metrics, noise_key
from benchmark.threads import apply_threads
from benchmark.tracking import RunStore, flatten
from clue_ai.features import open_store
from clue_ai.features.backbones import count_as_warned
from clue_ai.machine import cpu_description
from clue_ai.methods import Method, make_method, method_errors
from clue_ai.pipeline import ClassMap, Evaluation, Pipeline, RunResult
from clue_ai.preprocess import PreprocessConfig

log = logging.getLogger("clue_ai.bench")


@dataclass(frozen=True)
class RunEnv:
    """Where a run reports and what it may use (picklable: it travels to worker processes)."""

    tracking_uri: str
    experiment_id: str
    parent_id: str
    cache_dir: str
    device: str = "cpu"
    weights_dir: str | None = None
    threads: int = 1  # applied before the run starts, the same on every executor (benchmark.threads)
    quiet: bool = False  # the driver's --quiet: a worker process logs in the driver's format and level
    warned_backbones: tuple[str, ...] = ()  # random-weight warnings the driver printed: a worker does not repeat them
    tags: dict[str, str] = field(default_factory=dict)
    normal_class: str | None = None  # a detection spec's: its detection metrics are recorded too


def predictions_csv(evaluations: list[Evaluation]) -> bytes:
    """Every test prediction of a run, one row per (noise level, episode)."""
    out = io.StringIO()
    writer = csv.writer(out)
    classes = evaluations[0].classes
    writer.writerow(["noise_p", "episode", "label", "predicted", *[f"p_{c}" for c in classes]])
    for evaluation in evaluations:
        rows = zip(evaluation.ids, evaluation.truth, evaluation.predicted, evaluation.proba, strict=True)
        for episode_id, label, predicted, proba in rows:
            writer.writerow([evaluation.noise_p, episode_id, label, predicted, *[f"{v:.6f}" for v in proba]])
    return out.getvalue().encode()


def execute_runs(runs: list[RunConfig], envs: list[RunEnv]) -> list[dict[str, float]]:
    """Execute runs of one variant on different seeds, fitted together (:meth:`Pipeline.run_together`), and
    record each as its own finished child run; returns each run's clean-test metrics. If the batch fails,
    every run of it is recorded as failed (and re-run on resume)."""
    env = envs[0]
    if not logging.getLogger().handlers:  # a worker process: the driver's one format, once per process
        from clue_ai.cli.common import configure_logging

        configure_logging(env.quiet)
    count_as_warned(env.warned_backbones)
    apply_threads(env.threads)
    run_store = RunStore(env.tracking_uri)
    with contextlib.ExitStack() as stack:
        stack.callback(release_freed_heap)  # last, when the batch's arrays are freed: a large run's heap goes back
        run_ids = [
            stack.enter_context(_child_run(run_store, run, env, len(runs))) for run, env in zip(runs, envs, strict=True)
        ]
        scored = fit_and_score(runs, env)
        for run_id, run_env, (metrics, artifacts, extra_tags) in zip(run_ids, envs, scored, strict=True):
            if run_env.normal_class is not None:
                metrics.update(detection_metrics(artifacts["predictions.csv"], run_env.normal_class))
            run_store.log(run_id, metrics=metrics, tags=extra_tags)
            run_store.log_files(run_id, artifacts)
    return [metrics for metrics, _, _ in scored]


@contextlib.contextmanager
def _child_run(run_store: RunStore, run: RunConfig, env: RunEnv, fitted_together: int) -> Iterator[str]:
    """The run's child run in MLflow, tagged with its identity and its parameters logged."""
    tags = {
        **env.tags,
        "config_hash": run.config_hash,
        "variant_hash": run.variant_hash,
        "variant": run.variant,
        "method": run.method,
        "seed": str(run.seed),
        "dataset_fingerprint": run.dataset_fingerprint,
        "test_noise": json.dumps(run.test_noise),
        "profile": run.profile,
        "device": env.device,
        "cpu": cpu_description(),  # where it ran: the two machine kinds' numerics differ (docs/benchmark.md)
        "threads": str(env.threads),
        "fitted_together": str(fitted_together),  # its timings are the batch's share (clue_ai.pipeline)
    }
    with run_store.child_run(env.experiment_id, env.parent_id, f"{run.variant} · seed {run.seed}", tags) as run_id:
        params = flatten(run.model_dump(exclude={"spec_name", "variant", "class_map"}))
        params["class_map"] = json.dumps(run.class_map)  # its keys ("*") are not valid MLflow parameter names
        run_store.log(run_id, params=params)
        yield run_id


def fit_and_score(
    runs: list[RunConfig], env: RunEnv
) -> list[tuple[dict[str, float], dict[str, bytes], dict[str, str]]]:
    """The pipeline on ``runs`` (one variant, its seeds fitted together): each run's metrics, artifacts and tags."""
    run = runs[0]
    dataset = open_checked(run.dataset_path, run.dataset_fingerprint)
    test_dataset = None
    if run.test_dataset_path is not None:
        test_dataset = open_checked(run.test_dataset_path, run.test_dataset_fingerprint or "")
    store = open_store(env)
    pipeline = Pipeline(dataset, store, env.device, PreprocessConfig(**run.preprocess), logger=log)
    methods = [make_method(r.method, r.params) for r in runs]
    class_map = ClassMap(run.class_map) if run.class_map else None
    with method_errors(methods[0]):  # a failure in a plugin's code is one line naming the method, its file and line
        results = pipeline.run_together(
            methods, [r.seed for r in runs], run.test_size, run.test_noise, test_dataset, class_map, run.binary_normal
        )
    scored = []
    for one, method, result in zip(runs, methods, results, strict=True):
        metrics = run_metrics(result, method.epochs)
        metrics["store_frames_extracted"] = store.stats.frames_extracted / len(runs)
        metrics["store_cache_hits"] = store.stats.cache_hits / len(runs)
        clean = result.evaluations[0]
        confusion = {"classes": clean.classes, "matrix": clean.scores.confusion.tolist(), "noise_p": clean.noise_p}
        artifacts = {
            "predictions.csv": predictions_csv(result.evaluations),
            "confusion.json": json.dumps(confusion).encode(),
        }
        if one.explain_class is not None:
            test = pipeline.load(result.test_ids, test_dataset or dataset)
            with method_errors(method):
                artifacts.update(explanation_artifacts(method, pipeline, test, one.explain_class, one.seed))
        provenance = method.provenance
        tags = {"weights_provenance": json.dumps(provenance, sort_keys=True) if provenance else "none"}
        scored.append((metrics, artifacts, tags))
    return scored


def run_metrics(result: RunResult, epochs: int | None) -> dict[str, float]:
    """The flat metrics of a run: timings, the clean (p = 0) scores and every noise level's."""
    clean = result.evaluations[0]
    metrics: dict[str, float] = {
        "fit_seconds": result.fit.fit_seconds,
        "extract_seconds": result.fit.extract_seconds,
        "train_seconds": result.fit.train_seconds,
        "train_episodes": len(result.train_ids),
        "test_episodes": len(result.test_ids),
        "test_seconds": clean.seconds,
        **clean.scores.summary(),
    }
    if epochs:
        metrics["train_seconds_per_epoch"] = result.fit.train_seconds / epochs
    for evaluation in result.evaluations:
        metrics.update({f"{noise_key(evaluation.noise_p)}/{k}": v for k, v in evaluation.scores.summary().items()})
    return metrics


def explanation_artifacts(method: Method, pipeline: Pipeline, test: list, target_class: str, seed: int) -> dict:
    """Grad-CAM artifacts for the first test episode of ``target_class`` (none if the split has none)."""
    episode = next((e for e in test if e.label == target_class), None)
    if episode is None:
        return {}
    explanation = method.explain(episode, pipeline.context(seed))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, image=explanation.image, heatmap=explanation.heatmap)
    meta = {
        "episode": explanation.episode,
        "frame_index": explanation.frame_index,
        "target": explanation.target,
        "probabilities": explanation.probabilities,
    }
    return {"gradcam.npz": buffer.getvalue(), "gradcam.json": json.dumps(meta).encode()}
