"""The benchmark runner: specs → planned runs → skip what is recorded → execute the rest → MLflow.

Runs are independent (variant × seed). The driver checks the weights policy
(:mod:`benchmark.weights_policy`), plans every spec (:mod:`benchmark.plan`: datasets resolved or
simulated, runs identified by their config hash), creates each spec's MLflow experiment, skips runs
already recorded, and hands the rest, claimed one by one (:mod:`benchmark.dispatch`), to an executor
(:mod:`benchmark.executors`): this process, a local process pool, or Dask. A failing run is reported
with its config and does not stop the others.
"""

from __future__ import annotations

import logging
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from benchmark.datasets import SimulationProgress, unconfigured
from benchmark.dispatch import DispatchCounts, RunOutcome, SpecDispatch, dispatch_specs
from benchmark.executors import run_executor
from benchmark.plan import RunConfig, plan
from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec
from benchmark.threads import default_threads
from benchmark.tracking import RunStore
from benchmark.weights_policy import check_pretrained
from benchmark.work import Recorded, recorded
from clue_ai import __version__

log = logging.getLogger("clue_ai.bench")


@dataclass
class RunFailure:
    run: RunConfig
    error: str


@dataclass
class BenchResult(DispatchCounts):
    planned: int = 0
    failures: list[RunFailure] = field(default_factory=list)
    skipped_specs: dict[str, str] = field(default_factory=dict)  # optional spec -> why it did not run


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_specs(
    specs: Sequence[ExperimentSpec],
    options: BenchOptions,
    on_run_done: Callable[[RunOutcome], None] | None = None,
    progress: SimulationProgress | None = None,
    on_planned: Callable[[list[RunConfig], Recorded], None] | None = None,
    on_runs_started: Callable[[list[RunConfig]], None] | None = None,
) -> BenchResult:
    """Plan every spec, then skip, copy and execute spec by spec; ``on_planned(runs, recorded)``,
    ``on_runs_started(runs)`` as each batch is handed to the executor, ``on_run_done(outcome)``.

    Every spec is planned first (simulating a missing dataset, reported to ``progress``), so
    ``on_planned`` gets the whole reproduction's runs to do, in the order they are handed out, and a
    progress bar's ETA covers all of it (weighing each run by its cost: :mod:`benchmark.work`). Specs
    are then handed out in order so that a later spec finds the runs an earlier one recorded: a run whose
    config hash is finished in another spec's experiment (the paper reuses its VGG16-LSTM result in four
    tables) is copied with its artifacts instead of being trained again. A spec's last runs in flight do
    not hold the next spec back (:func:`benchmark.dispatch.dispatch_specs`).
    """
    check_pretrained(specs, options)  # before any dataset is simulated or opened, before the store exists
    profile = options.loaded_profile()  # a bad profile fails before any store is created
    run_store = RunStore(options.resolved_tracking_uri, options.artifact_root)
    result = BenchResult()
    base_tags = {
        "git_commit": git_commit(),
        "clue_ai_version": __version__,
        "profile": options.profile,
        "device": options.device,
        # runs executing side by side: the conditions a run's timings were taken in
        "workers": "dask" if options.executor == "dask" else str(max(options.workers, 1)),
    }
    threads = options.threads or default_threads(options.workers)
    executor = run_executor(options)
    try:
        planned = []
        for spec in specs:
            reason = unconfigured(spec, profile)
            if reason is not None:
                log.warning("%s: %s", spec.name, reason)
                result.skipped_specs[spec.name] = reason
                continue
            runs = plan(spec, options, progress, profile)
            experiment_id = run_store.experiment_id(spec.name)
            done = run_store.finished_hashes(experiment_id)
            pending = [run for run in runs if run.config_hash not in done]
            result.planned += len(runs)
            result.skipped += len(runs) - len(pending)
            planned.append((spec, runs, experiment_id, pending))
        if on_planned:
            to_run = [run for *_, pending in planned for run in pending]
            finished = run_store.finished_by_hash().values() if to_run else ()
            on_planned(to_run, recorded(finished, {run.variant_hash for run in to_run}))
        work = []
        for spec, runs, experiment_id, pending in planned:
            seeds = {label: sum(1 for r in runs if r.variant == label) for label in {r.variant for r in runs}}
            normal = spec.normal_class if spec.task == "detection" else None
            dispatch = SpecDispatch(
                run_store,
                experiment_id,
                spec.name,
                base_tags,
                threads,
                options,
                result,
                seeds,
                normal,
                profile.fit_together,
                on_runs_started,
            )
            work.append((dispatch, pending))
        for outcome in dispatch_specs(work, executor):
            run = outcome.run
            if outcome.error is not None:
                result.failures.append(RunFailure(run, outcome.error))
                log.error(
                    "run failed: %s seed %s of %s (%s): %s",
                    run.variant,
                    run.seed,
                    run.spec_name,
                    run.config_hash,
                    outcome.error,
                )
            if on_run_done:
                on_run_done(outcome)
    finally:
        executor.close()
        run_store.claims.close()
    return result


__all__ = ["BenchResult", "RunFailure", "git_commit", "run_specs"]
