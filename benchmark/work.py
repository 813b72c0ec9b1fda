"""What each planned run is expected to cost, so that the runs' progress bar can say how long is left.

**Before any run has finished** a run's work is a prior, in average runs: 1 (fit on clean features, predict
the clean test set) plus, for each noisy test level, :data:`NOISY_LEVEL_WORK` times the share of its test set
whose corrupted frames no run planned before it extracts. The corrupted recording is one per (episode, frame,
p), shared by every seed and method with the same backbone (:mod:`clue_ai.preprocess`), so the first seed of a
level pays for its whole test set, a later seed only for the episodes no earlier seed tested —
``(1 - test_size)^k`` of them after ``k`` seeds, the splits being independent draws — and another variant on
the same backbone, seed and split nothing. A method without a backbone (no resolved weights) reads its noisy
frames at the cost of clean ones. A run a later spec plans again (the same config hash) is copied from the
first, not trained: :data:`COPY_WORK`. **Where the last report priced a variant** (``bench render`` writes each
variant's median recurring run seconds into ``report.json``, :func:`benchmark.render.report.recorded_cost`, and
``reproduce`` reads the one it will overwrite when it is of the same profile: :func:`reported_costs`), its runs
cost that price over the median planned variant's instead, so that FINO-Net's first seed is expected to take
several typical runs before it has started, not one. The report may come from another machine kind or dataset
draw: the ratios carry over better than the seconds, and finished runs replace them either way.

**As runs finish** (:class:`RunningEstimate`) the work is counted in seconds of run time: a run executed here
adds the seconds it took, and every pending run is re-estimated as its prior times the seconds per unit of
prior that its own variant's finished runs took (its seeds cost about the same), or, for a variant none of
whose runs has finished, the median variant's; each without the training features it extracted (the first
seed on a backbone extracts them, the others read them from the store). Runs of one variant can cost 30
times those of another (a ResNet101 map without pooling against vision alone, pooled; FINO-Net's
convolutions against an HMM): weighed equally, the standard reproduction's ETA said 1.9 minutes with 18 to
go, and the quick demo's 18 with 4 to go. A resumed reproduction starts from what its store already records
(:func:`recorded`: the executed runs of its variants, each taken as one average run, and the configs it
will copy).

**While runs are in flight** (:meth:`RunningEstimate.started`) the seconds they have run count as done, and
a run that has taken longer than expected is expected to take at least what it has taken: for a variant none
of whose runs has finished (FINO-Net's first seed, priced at the median variant's rate, takes eight times
that), its other runs' rate is at least its running one's seconds so far per unit of prior, so the estimate
grows while the run does instead of jumping when it ends. Not from a run that may be extracting its training
features (the first on its backbone and dataset: VGG16's takes minutes, its other seeds seconds); one on
features a finished run has extracted, or without a backbone, bounds its variant.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.dispatch import RunOutcome
from benchmark.plan import RunConfig
from benchmark.records import recurring_seconds, run_seconds

NOISY_LEVEL_WORK = 1.5
"""A whole test set's noisy features at one level, in average runs. From issue 23's account of the quick
demo on a CPU without bf16 units: its last 14 runs, with the noise sweep's 24 noisy test sets (6 runs × 4
levels, each then extracted per seed), took about 10 of its 23 minutes, the 74 runs before them 13: the
noisy sets came to about 0.27 min each, an average run to 0.18."""

logger = logging.getLogger(__name__)

COPY_WORK = 1 / 64
"""A run copied from another spec's record (its metrics and artifacts, no training), in average runs."""

RunKey = tuple[str, str]
"""A planned run: its spec and config hash (two specs may plan one config: the second copies it)."""


VariantKey = tuple[str, str]
"""A variant as reports name it: its spec and label (its hash changes with the code, the dataset, the weights)."""


def run_key(run: RunConfig) -> RunKey:
    return run.spec_name, run.config_hash


def _training_features(run: RunConfig) -> str | None:
    """What decides a run's training features (None: a method without a backbone extracts none)."""
    if not run.weights:
        return None
    return json.dumps((run.dataset_fingerprint, run.weights, run.preprocess), sort_keys=True, default=str)


def _extraction(run: RunConfig) -> str:
    """What decides a run's noisy test features, and which episodes it tests (the split: seed aside)."""
    fields = (run.dataset_fingerprint, run.test_dataset_fingerprint, run.test_size, run.weights, run.preprocess)
    return json.dumps(fields, sort_keys=True, default=str)


def run_work(
    runs: Sequence[RunConfig],
    finished: frozenset[str] = frozenset(),
    reported: Mapping[VariantKey, float] | None = None,
) -> dict[RunKey, float]:
    """Each run's prior work (see the module doc), for runs that execute in the order given; a run whose config
    is ``finished`` in the store already (in another spec) is copied. A run whose variant the last report priced
    (``reported``: seconds by (spec, variant label), :func:`reported_costs`) costs that over the median of the
    planned variants' prices: its price in typical runs, the same unit as an unpriced run's."""
    reported = reported or {}
    priced = {key: reported[key] for run in runs if reported.get(key := (run.spec_name, run.variant), 0.0) > 0}
    typical = float(np.median(list(priced.values()))) if priced else 1.0
    seeds_seen: dict[tuple[str, float], set[int]] = {}
    planned: set[str] = set(finished)
    work: dict[RunKey, float] = {}
    for run in runs:
        if run.config_hash in planned:  # a copy of a run recorded, or planned before it by another spec
            work[run_key(run)] = COPY_WORK
            continue
        planned.add(run.config_hash)
        cost = 1.0
        tested = 1.0 if run.test_dataset_fingerprint else run.test_size  # a cross-dataset run tests every episode
        noisy = [p for p in run.test_noise if p > 0] if run.weights else []
        for p in noisy:
            seeds = seeds_seen.setdefault((_extraction(run), p), set())
            if run.seed not in seeds:
                cost += NOISY_LEVEL_WORK * (1.0 - tested) ** len(seeds)
                seeds.add(run.seed)
        price = priced.get((run.spec_name, run.variant))
        work[run_key(run)] = cost if price is None else price / typical
    return work


def reported_costs(summary: Path, profile: str) -> dict[VariantKey, float]:
    """The seconds each variant's runs took in the report last rendered at ``summary`` (its ``report.json``'s
    ``run_seconds``, by (spec, variant label)), when it is of ``profile``; empty when there is none, it is of
    another profile, or it was rendered before reports priced their variants. An unreadable one is named in a
    warning and ignored: a progress estimate is not worth failing a reproduction for."""
    if not summary.is_file():
        return {}
    try:
        data = json.loads(summary.read_text(encoding="utf-8"))
        if data.get("profile") != profile:
            return {}
        by_spec = data.get("run_seconds", {})
        return {(spec, label): float(seconds) for spec, rows in by_spec.items() for label, seconds in rows.items()}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError, TypeError, ValueError) as error:
        logger.warning("%s: not read for the progress estimate (%s: %s)", summary, type(error).__name__, error)
        return {}


@dataclass(frozen=True)
class Recorded:
    """What the store already holds of a reproduction's work: by variant hash, ``(seconds, extract_seconds)`` of
    its executed runs, and the config hashes finished (a pending run of one of them will be copied, not run)."""

    costs: Mapping[str, Sequence[tuple[float, float]]] = field(default_factory=dict)
    hashes: frozenset[str] = frozenset()


def recorded(finished: Iterable[Any], variant_hashes: Iterable[str]) -> Recorded:
    """What a store's finished seed runs (MLflow runs) say of the given variants: each executed run's duration and
    training-feature extraction (copies took no training, so they say nothing), and every finished config."""
    wanted, costs, hashes = set(variant_hashes), {}, set()
    for run in finished:
        hashes.add(run.data.tags["config_hash"])
        variant = run.data.tags.get("variant_hash")
        if variant in wanted and "copied_from" not in run.data.tags and run.info.end_time:
            costs.setdefault(variant, []).append((run_seconds(run), run.data.metrics.get("extract_seconds", 0.0)))
    return Recorded(costs, frozenset(hashes))


@dataclass
class RunningEstimate:
    """The reproduction's work, done and left, re-estimated from the seconds its finished runs took.

    ``done`` (finished runs) and :meth:`done_by`, :meth:`left` and :meth:`total` (at a time ``now`` of the clock
    :meth:`started` was given, in-flight runs counted) are in seconds of run time once a run executed here has
    finished or started (before, in units of prior: nothing is done yet); a progress bar on them gives an ETA
    of the work left at the rate seen so far (run-seconds per wall second: about the number of workers)."""

    runs: Sequence[RunConfig]
    recorded: Recorded = field(default_factory=Recorded)  # what the store held before these runs
    reported: Mapping[VariantKey, float] = field(default_factory=dict)  # the last report's prices (reported_costs)
    done: float = 0.0
    _prior: dict[RunKey, float] = field(init=False)
    _pending: dict[RunKey, RunConfig] = field(init=False)
    _by_variant: dict[str, list[float]] = field(init=False, default_factory=dict)  # [seconds, prior] finished
    _running: dict[RunKey, tuple[float, int]] = field(init=False, default_factory=dict)  # started at, batch size
    _extracted: set[str] = field(init=False, default_factory=set)  # training features a finished run extracted

    def __post_init__(self) -> None:
        self._prior = run_work(self.runs, self.recorded.hashes, self.reported)
        self._pending = {run_key(run): run for run in self.runs}
        for variant, costs in self.recorded.costs.items():
            recurring = sum(recurring_seconds(seconds, extract) for seconds, extract in costs)
            self._by_variant[variant] = [recurring, float(len(costs))]

    def started(self, runs: Sequence[RunConfig], at: float) -> None:
        """``runs``, one batch, were handed to the executor at ``at``; each is credited its share of the batch's
        seconds while it runs."""
        for run in runs:
            self._running[run_key(run)] = (at, len(runs))

    def finished(self, outcome: RunOutcome) -> float:
        """Count a finished run in; returns the work it adds to what is done."""
        key = run_key(outcome.run)
        self._pending.pop(key, None)
        self._running.pop(key, None)
        if outcome.seconds is None or outcome.error is not None:  # skipped, copied or failed: no time to learn
            return 0.0
        if (features := _training_features(outcome.run)) is not None:
            self._extracted.add(features)
        prior = self._prior.get(key, 1.0)
        recurring = recurring_seconds(outcome.seconds, outcome.extract_seconds)
        seen = self._by_variant.setdefault(outcome.run.variant_hash, [0.0, 0.0])
        seen[0] += recurring
        seen[1] += prior
        self.done += outcome.seconds
        return outcome.seconds

    def _elapsed(self, key: RunKey, now: float) -> float:
        """A running run's share of its batch's seconds by ``now`` (0 for a time before it started, and before any
        run's seconds are known: until then the work is counted in units of prior, not in seconds)."""
        if not self._by_variant:
            return 0.0
        at, batch = self._running[key]
        return max(now - at, 0.0) / batch

    def done_by(self, now: float = 0.0) -> float:
        """The finished runs' seconds and the running ones' so far."""
        return self.done + sum(self._elapsed(key, now) for key in self._running)

    def left(self, now: float = 0.0) -> float:
        """The pending runs' expected work: each its prior times its variant's seconds per prior, or, for a variant
        not seen yet, the median variant's (a few heavy variants would pull a mean over every run far up) or what
        its runs in flight have taken so far, whichever is more (module docstring); a run in flight, what it is
        expected to take beyond what it has taken."""
        rates = [seconds / prior for seconds, prior in self._by_variant.values() if prior]
        overall = float(np.median(rates)) if rates else 1.0
        unseen: dict[str, float] = {}  # variant → the least rate its running runs show
        for key in self._running.keys() & self._pending.keys():
            run = self._pending[key]
            features = _training_features(run)
            if run.variant_hash not in self._by_variant and (features is None or features in self._extracted):
                taken = self._elapsed(key, now) / self._prior[key]
                unseen[run.variant_hash] = max(unseen.get(run.variant_hash, overall), taken)
        left = 0.0
        for key, run in self._pending.items():
            seconds, prior = self._by_variant.get(run.variant_hash, (0.0, 0.0))
            expected = self._prior[key] * (seconds / prior if prior else unseen.get(run.variant_hash, overall))
            left += max(expected - self._elapsed(key, now), 0.0) if key in self._running else expected
        return left

    def total(self, now: float = 0.0) -> float:
        return self.done_by(now) + self.left(now)


__all__ = [
    "COPY_WORK",
    "NOISY_LEVEL_WORK",
    "Recorded",
    "RunningEstimate",
    "recorded",
    "reported_costs",
    "run_key",
    "run_work",
]
