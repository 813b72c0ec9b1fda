"""What each planned run is expected to cost, so that the runs' progress bar knows noise runs are larger.

A run's work is 1 (fit on clean features, predict the clean test set: an average run) plus, for each
noisy test level, :data:`NOISY_LEVEL_WORK` times the share of its test set whose corrupted frames no run
planned before it extracts. The corrupted recording is one per (episode, frame, p), shared by every
seed and method with the same backbone (:mod:`clue_ai.preprocess`), so the first seed of a level pays
for its whole test set, a later seed only for the episodes no earlier seed tested — ``(1 - test_size)^k``
of them after ``k`` seeds, the splits being independent draws — and another variant on the same backbone,
seed and split nothing. A method without a backbone (no resolved weights) reads its noisy frames at the
cost of clean ones.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from benchmark.plan import RunConfig

NOISY_LEVEL_WORK = 1.5
"""A whole test set's noisy features at one level, in average runs. From issue 23's account of the quick
demo on a CPU without bf16 units: its last 14 runs, with the noise sweep's 24 noisy test sets (6 runs × 4
levels, each then extracted per seed), took about 10 of its 23 minutes, the 74 runs before them 13: the
noisy sets came to about 0.27 min each, an average run to 0.18."""


def _extraction(run: RunConfig) -> str:
    """What decides a run's noisy test features, and which episodes it tests (the split: seed aside)."""
    fields = (run.dataset_fingerprint, run.test_dataset_fingerprint, run.test_size, run.weights, run.preprocess)
    return json.dumps(fields, sort_keys=True, default=str)


def run_work(runs: Sequence[RunConfig]) -> dict[str, float]:
    """Each run's expected work by config hash, for runs that execute in the order given (see the module doc)."""
    seeds_seen: dict[tuple[str, float], set[int]] = {}
    work: dict[str, float] = {}
    for run in runs:
        cost = 1.0
        tested = 1.0 if run.test_dataset_fingerprint else run.test_size  # a cross-dataset run tests every episode
        noisy = [p for p in run.test_noise if p > 0] if run.weights else []
        for p in noisy:
            seeds = seeds_seen.setdefault((_extraction(run), p), set())
            if run.seed not in seeds:
                cost += NOISY_LEVEL_WORK * (1.0 - tested) ** len(seeds)
                seeds.add(run.seed)
        # in 64ths of a run: binary fractions add up exactly, so the bar ends at its total in any order of finishing
        work.setdefault(run.config_hash, round(cost * 64) / 64)  # planned twice (a later spec copies it): the first
    return work


__all__ = ["NOISY_LEVEL_WORK", "run_work"]
