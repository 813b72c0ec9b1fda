"""Handing out one spec's pending runs on a shared store: claim, ask again, copy or submit, release.

Several drivers may work on one store at once. Each run is claimed (:class:`benchmark.claims.Claims`)
just before it is submitted, and only then is "already recorded" asked again and the run's unfinished
leftovers (a killed run) deleted; a run another live driver has claimed is left to it. A run whose
config is finished in another spec's experiment is copied with its artifacts instead of being run.
Runs are submitted as the executor frees up, so two drivers share a spec's runs rather than one
taking them all. Specs are handed out in order (:func:`dispatch_specs`), but a spec's last runs do not hold
the next one back: once a spec has nothing left to hand out, a free worker takes the next spec's first run
that no earlier spec has still to finish (that one waits, to be copied). At spec ends one worker used to
sit idle while the other finished: the quick demo's workers were 90 % busy, some specs 78 %.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from collections.abc import Set as AbstractSet
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmark.execute import RunEnv, execute_runs
from benchmark.executors import RunExecutor
from benchmark.plan import RunConfig
from benchmark.records import detection_metrics
from benchmark.settings import BenchOptions
from benchmark.tracking import RunStore
from clue_ai.features.backbones import random_fallback_warnings
from clue_ai.methods import get_method


@dataclass
class DispatchCounts:
    """What became of the runs handed out (the runner's summary adds them up)."""

    skipped: int = 0  # already recorded in the spec's experiment (found at planning, or again under the claim)
    copied: int = 0  # recorded by another spec with the same config: copied, not re-run
    executed: int = 0
    claimed_elsewhere: int = 0  # being run by another live process on the same store: left to it
    removed_unfinished: int = 0


@dataclass(frozen=True)
class RunOutcome:
    """What became of one handed-out run: its error (None: it succeeded, or needed no executing), and for a run
    executed here the wall seconds its batch took, shared equally by the batch's runs (None for a run skipped,
    copied or left to another process), and the seconds of it spent extracting training features (its
    ``extract_seconds``: paid once, later seeds of the variant find the features in the store)."""

    run: RunConfig
    error: str | None = None
    seconds: float | None = None
    extract_seconds: float = 0.0


@dataclass
class SpecDispatch:
    """One spec's pending runs on one store: claimed, re-checked, copied or submitted, released."""

    run_store: RunStore
    experiment_id: str
    spec_name: str
    base_tags: dict[str, str]
    threads: int
    options: BenchOptions
    counts: DispatchCounts
    seeds_planned: dict[str, int] = field(default_factory=dict)  # by variant: what the renderer expects
    normal_class: str | None = None  # a detection spec's: every run it records, executed or copied, carries
    # its detection metrics (the source of a copy, e.g. the comparative spec's, did not record them)
    fit_together: int = 1  # the profile's: seeds of one variant executed as one batch (dispatch_specs)
    on_submit: Callable[[list[RunConfig]], None] | None = None  # told each batch as it is handed to the executor
    parents: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.elsewhere: dict[str, Any] | None = None  # finished runs by config hash, read when the spec starts

    def hand_out(
        self, queue: list[RunConfig], waiting: AbstractSet[str], finished_here: AbstractSet[str]
    ) -> tuple[list[tuple[RunConfig, str, RunEnv]], list[RunOutcome]]:
        """Take the next batch off ``queue`` (from its first run whose config is not ``waiting`` for an earlier
        spec to finish it), claimed and prepared: the runs to submit with their claims and envs, and the outcomes
        of those that need no executing (recorded meanwhile, copied, or being run by another live process).
        ``finished_here``: the configs this driver has executed so far, which a later spec copies."""
        if self.elsewhere is None:
            self.elsewhere = self.run_store.finished_by_hash()
        batch, outcomes = [], []
        for run in self._next_batch(queue, waiting):
            claim = self.run_store.claims.acquire(self.experiment_id, run.config_hash)
            if claim is None:  # another live process is on it
                self.counts.claimed_elsewhere += 1
                outcomes.append(RunOutcome(run))
                continue
            if run.config_hash in finished_here and run.config_hash not in self.elsewhere:
                # an earlier spec ran it since this one started: read that one run, not the whole store again
                self.elsewhere.update(self.run_store.finished_by_hash(run.config_hash))
            env = self._prepare(run)
            if env is None:  # recorded meanwhile, or copied from another spec
                self.run_store.claims.release(claim)
                outcomes.append(RunOutcome(run))
                continue
            batch.append((run, claim, env))
        return batch, outcomes

    def _next_batch(self, queue: list[RunConfig], waiting: AbstractSet[str]) -> list[RunConfig]:
        """Take the first run of ``queue`` whose config is not ``waiting`` off it, with the later seeds of its
        variant when they are fitted together."""
        first = next(run for run in queue if run.config_hash not in waiting)
        batch = [first]
        if self.fit_together > 1 and first.explain_class is None and get_method(first.method).trains_together():
            mates = [run for run in queue if run is not first and run.variant_hash == first.variant_hash]
            batch += [run for run in mates if run.config_hash not in waiting][: self.fit_together - 1]
        for run in batch:
            queue.remove(run)
        return batch

    def _prepare(self, run: RunConfig) -> RunEnv | None:
        """Under the run's claim: None if it is recorded (asked again now) or was copied; else its RunEnv."""
        if self.run_store.is_recorded(self.experiment_id, run.config_hash):
            self.counts.skipped += 1
            return None
        self.counts.removed_unfinished += self.run_store.delete_unfinished(self.experiment_id, run.config_hash)
        if run.variant_hash not in self.parents:
            tags = {**self.base_tags, "variant": run.variant, "method": run.method, "spec": self.spec_name}
            self.parents[run.variant_hash] = self.run_store.parent_run_id(
                self.experiment_id, run.variant_hash, run.variant, tags
            )
        parent = self.parents[run.variant_hash]
        if run.config_hash in self.elsewhere:
            name = f"{run.variant} · seed {run.seed}"
            tags = {"spec": self.spec_name, "variant": run.variant, "seeds_planned": self._seeds(run)}
            source = self.elsewhere[run.config_hash]
            self.run_store.copy_run(source, self.experiment_id, parent, name, tags, self._detection_metrics)
            self.counts.copied += 1
            return None
        return RunEnv(
            tracking_uri=self.options.resolved_tracking_uri,
            experiment_id=self.experiment_id,
            parent_id=parent,
            cache_dir=str(Path(self.options.cache_dir).resolve()),
            device=self.options.device,
            weights_dir=str(self.options.weights_dir.resolve()) if self.options.weights_dir else None,
            threads=self.threads,
            quiet=logging.getLogger().level >= logging.ERROR,
            warned_backbones=random_fallback_warnings(),
            tags={**self.base_tags, "spec": self.spec_name, "seeds_planned": self._seeds(run)},
            normal_class=self.normal_class,
        )

    def _detection_metrics(self, artifacts: Mapping[str, bytes]) -> dict[str, float]:
        """A copied run's detection metrics, from its predictions as the executor computes them (none outside a
        detection spec)."""
        if self.normal_class is None:
            return {}
        return detection_metrics(artifacts["predictions.csv"], self.normal_class)

    def _seeds(self, run: RunConfig) -> str:
        return str(self.seeds_planned.get(run.variant, 0))


def dispatch_specs(work: Sequence[tuple[SpecDispatch, list[RunConfig]]], executor: RunExecutor) -> Iterator[RunOutcome]:
    """Yield a :class:`RunOutcome` for every pending run of every spec, at most ``executor.capacity`` batches in
    flight, handed out in order (module docstring): a free worker takes the first spec's next run, or, once that
    spec has nothing left to hand out, the next spec's first run whose config no earlier spec has still to finish.

    A batch is one run, or up to ``fit_together`` seeds of one variant whose method trains models together
    (:meth:`~clue_ai.methods.Method.trains_together`), executed as one task (:func:`execute_runs`)."""
    queues = [(dispatch, list(pending)) for dispatch, pending in work]
    in_flight: dict[Future, tuple[float, SpecDispatch, list[tuple[RunConfig, str]]]] = {}  # submitted when, by whom
    finished_here: set[str] = set()
    while any(queue for _, queue in queues) or in_flight:
        while len(in_flight) < executor.capacity:
            taken = _take_next(queues, in_flight, finished_here)
            if taken is None:
                break
            dispatch, batch, outcomes = taken
            yield from outcomes
            if batch:
                runs, envs = [r for r, _, _ in batch], [e for _, _, e in batch]
                if dispatch.on_submit is not None:
                    dispatch.on_submit(runs)
                submitted = time.monotonic()  # before: the inline executor runs the batch within submit
                future = executor.submit(execute_runs, runs, envs)
                in_flight[future] = (submitted, dispatch, [(r, c) for r, c, _ in batch])
        if not in_flight:
            continue
        finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
        for future in finished:
            error = future.exception()
            submitted, dispatch, runs_claimed = in_flight.pop(future)
            seconds = (time.monotonic() - submitted) / len(runs_claimed)
            metrics = future.result() if error is None else [{} for _ in runs_claimed]
            for (run, claim), run_metrics in zip(runs_claimed, metrics, strict=True):
                dispatch.run_store.claims.release(claim)
                if error is None:
                    dispatch.counts.executed += 1
                    finished_here.add(run.config_hash)
                failure = None if error is None else f"{type(error).__name__}: {error}"
                yield RunOutcome(run, failure, seconds, run_metrics.get("extract_seconds", 0.0))


def _take_next(
    queues: list[tuple[SpecDispatch, list[RunConfig]]],
    in_flight: Mapping[Future, tuple[float, SpecDispatch, list[tuple[RunConfig, str]]]],
    finished_here: set[str],
) -> tuple[SpecDispatch, list[tuple[RunConfig, str, RunEnv]], list[RunOutcome]] | None:
    """The next batch to hand out and the outcomes of the runs taken with it that need no executing, or None
    while every run left waits for a config an earlier spec has still to finish."""
    unfinished: set[str] = set()  # configs the specs before this one have queued or running
    for dispatch, queue in queues:
        if any(run.config_hash not in unfinished for run in queue):
            return dispatch, *dispatch.hand_out(queue, unfinished, finished_here)
        unfinished.update(run.config_hash for run in queue)
        running = (runs for _, owner, runs in in_flight.values() if owner is dispatch)
        unfinished.update(run.config_hash for runs in running for run, _ in runs)
    return None


__all__ = ["DispatchCounts", "RunOutcome", "SpecDispatch", "dispatch_specs"]
