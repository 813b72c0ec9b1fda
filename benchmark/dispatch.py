"""Handing out one spec's pending runs on a shared store: claim, ask again, copy or submit, release.

Several drivers may work on one store at once. Each run is claimed (:class:`benchmark.claims.Claims`)
just before it is submitted, and only then is "already recorded" asked again and the run's unfinished
leftovers (a killed run) deleted; a run another live driver has claimed is left to it. A run whose
config is finished in another spec's experiment is copied with its artifacts instead of being run.
Runs are submitted as the executor frees up, so two drivers share a spec's runs rather than one
taking them all.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path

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
    fit_together: int = 1  # the profile's: seeds of one variant executed as one batch (see execute)
    on_submit: Callable[[list[RunConfig]], None] | None = None  # told each batch as it is handed to the executor
    parents: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.elsewhere = self.run_store.finished_by_hash()

    def execute(self, pending: list[RunConfig], executor: RunExecutor) -> Iterator[RunOutcome]:
        """Yield a :class:`RunOutcome` for every pending run, at most ``executor.capacity`` batches in flight.

        A batch is one run, or up to ``fit_together`` seeds of one variant whose method trains models together
        (:meth:`~clue_ai.methods.Method.trains_together`), executed as one task (:func:`execute_runs`)."""
        claims = self.run_store.claims
        queue = list(pending)
        in_flight: dict[Future, tuple[float, list[tuple[RunConfig, str]]]] = {}  # submitted when, its runs
        while queue or in_flight:
            while queue and len(in_flight) < executor.capacity:
                batch = []
                for run in self._next_batch(queue):
                    claim = claims.acquire(self.experiment_id, run.config_hash)
                    if claim is None:  # another live process is on it
                        self.counts.claimed_elsewhere += 1
                        yield RunOutcome(run)
                        continue
                    env = self._prepare(run)
                    if env is None:  # recorded meanwhile, or copied from another spec
                        claims.release(claim)
                        yield RunOutcome(run)
                        continue
                    batch.append((run, claim, env))
                if batch:
                    runs, envs = [r for r, _, _ in batch], [e for _, _, e in batch]
                    if self.on_submit is not None:
                        self.on_submit(runs)
                    submitted = time.monotonic()  # before: the inline executor runs the batch within submit
                    future = executor.submit(execute_runs, runs, envs)
                    in_flight[future] = (submitted, [(r, c) for r, c, _ in batch])
            if not in_flight:
                continue
            finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            for future in finished:
                error = future.exception()
                submitted, runs_claimed = in_flight.pop(future)
                seconds = (time.monotonic() - submitted) / len(runs_claimed)
                metrics = future.result() if error is None else [{} for _ in runs_claimed]
                for (run, claim), run_metrics in zip(runs_claimed, metrics, strict=True):
                    claims.release(claim)
                    if error is None:
                        self.counts.executed += 1
                    failure = None if error is None else f"{type(error).__name__}: {error}"
                    yield RunOutcome(run, failure, seconds, run_metrics.get("extract_seconds", 0.0))

    def _next_batch(self, queue: list[RunConfig]) -> list[RunConfig]:
        """Take the next run off ``queue``, with the later seeds of its variant when they are fitted together."""
        first = queue.pop(0)
        if self.fit_together < 2 or first.explain_class is not None or not get_method(first.method).trains_together():
            return [first]
        batch = [first, *[run for run in queue if run.variant_hash == first.variant_hash][: self.fit_together - 1]]
        for run in batch[1:]:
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


__all__ = ["DispatchCounts", "RunOutcome", "SpecDispatch"]
