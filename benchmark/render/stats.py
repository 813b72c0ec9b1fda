"""The statistics every table and figure prints, from the per-episode predictions each run recorded.

What is computed, with scipy.stats (nothing hand-rolled but the weighted F1 itself and Holm's step):

* **n** — the test predictions pooled over a row's seeds (seeds × test episodes).
* **95 % CI** of the pooled weighted F1: a percentile bootstrap over the pooled predictions
  (``scipy.stats.bootstrap``, paired truth/prediction resampling, 2 000 resamples, seeded).
* **Paired comparison with the reference row** (the spec's ``reference:``, by default its full
  CLUE-AI model or its first variant: :meth:`benchmark.spec.ExperimentSpec.reference_among`): the
  rows predicted the *same* episodes of the *same* seeds' splits, so each (seed, episode) is a pair.
  An approximate-randomisation test (``scipy.stats.permutation_test``
  with ``permutation_type="samples"``: each pair's two predictions are swapped at random, 5 000
  times) of the difference in pooled weighted F1, two-sided. Within a table the p-values are
  Holm-corrected (step-down; controls the family-wise error at 5 %). A difference is *resolved*
  when its corrected p < 0.05; otherwise the data do not tell the rows apart.
* **MDE** beside each paired test — the smallest true difference in pooled F1 that these pairs
  resolve with 80 % power: ``(z(1 − α′/2) + z(0.8)) · SE`` (normal approximation), SE being the
  standard deviation of the test's own permutation distribution (the difference's standard error
  under no difference, from the pairs' disagreements), and α′ = 0.05 / m for a table of m tests —
  the level Holm's first step tests at. Holm rejects whatever that Bonferroni level rejects, so a
  difference of the MDE is resolved with at least 80 % power whatever the other rows; a row that
  predicts every pair as the reference does has no variance to size it from (no MDE).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

ALPHA = 0.05
POWER = 0.8  # of the minimum detectable effect
BOOTSTRAP_RESAMPLES = 2000
PERMUTATION_RESAMPLES = 5000
SEED = 0


@dataclass(frozen=True)
class Predictions:
    """A row's clean test predictions pooled over seeds, keyed by (seed, episode)."""

    keys: tuple[tuple[int, str], ...]
    truth: np.ndarray  # class indices
    predicted: np.ndarray
    n_classes: int

    def __len__(self) -> int:
        return len(self.keys)

    def aligned(self, other: Predictions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(truth, ours, theirs) over the pairs both rows predicted."""
        theirs = dict(zip(other.keys, other.predicted, strict=True))
        shared = [k for k, key in enumerate(self.keys) if key in theirs]
        return (
            self.truth[shared],
            self.predicted[shared],
            np.array([theirs[self.keys[k]] for k in shared], dtype=np.int64),
        )


def parse_predictions(csv_by_seed: Mapping[int, bytes], classes: Sequence[str], noise_p: float = 0.0) -> Predictions:
    """Pool the ``predictions.csv`` artifacts of a row's runs (seed → bytes) at one noise level."""
    keys, truth, predicted = [], [], []
    index = {c: k for k, c in enumerate(classes)}
    for seed in sorted(csv_by_seed):
        for row in csv.DictReader(io.StringIO(csv_by_seed[seed].decode())):
            if abs(float(row["noise_p"]) - noise_p) > 1e-9:
                continue
            keys.append((seed, row["episode"]))
            truth.append(index[row["label"]])
            predicted.append(index[row["predicted"]])
    return Predictions(tuple(keys), np.array(truth, dtype=np.int64), np.array(predicted, dtype=np.int64), len(classes))


def weighted_f1(truth: np.ndarray, predicted: np.ndarray, n_classes: int) -> float:
    """Support-weighted F1 (scikit-learn's ``average="weighted"``, 0 for a class never predicted)."""
    confusion = np.bincount(truth * n_classes + predicted, minlength=n_classes * n_classes).reshape(n_classes, -1)
    tp = np.diag(confusion).astype(np.float64)
    support, predicted_count = confusion.sum(axis=1), confusion.sum(axis=0)
    denominator = support + predicted_count
    f1 = np.divide(2 * tp, denominator, out=np.zeros(n_classes), where=denominator > 0)
    return float((f1 * support).sum() / max(support.sum(), 1))


def chance_f1(truth: np.ndarray, n_classes: int) -> float:
    """The weighted F1 a uniform random guess tends to on these labels (many predictions).

    A class of share ``s`` is then predicted a ``1/K`` share of the time, with recall ``1/K`` and precision
    ``s``: its F1 is ``2 s / (1 + s K)``. Balanced classes give ``1/K`` (14.3 % for seven), and a constant
    prediction there scores ``2 / (K (K + 1))`` (3.6 %): a row far below chance has stopped guessing.
    """
    share = np.bincount(truth, minlength=n_classes) / max(len(truth), 1)
    return float((share * 2 * share / (1 + share * n_classes)).sum())


def f1_interval(predictions: Predictions) -> tuple[float, float, float]:
    """(pooled F1, CI low, CI high); a degenerate sample gives a zero-width interval."""
    point = weighted_f1(predictions.truth, predictions.predicted, predictions.n_classes)
    if len(predictions) < 2:
        return point, point, point

    def statistic(truth: np.ndarray, predicted: np.ndarray) -> float:
        return weighted_f1(truth, predicted, predictions.n_classes)

    result = stats.bootstrap(
        (predictions.truth, predictions.predicted),
        statistic,
        paired=True,
        vectorized=False,
        n_resamples=BOOTSTRAP_RESAMPLES,
        method="percentile",
        rng=np.random.default_rng(SEED),
    )
    low, high = result.confidence_interval
    return point, float(low), float(high)


@dataclass(frozen=True)
class PairedTest:
    """A row against the reference over the (seed, episode) pairs both predicted."""

    delta: float  # pooled F1 row − reference
    p: float  # two-sided
    pairs: int
    se: float  # the difference's standard error under no difference (its permutation distribution's SD)


def paired_test(row: Predictions, reference: Predictions) -> PairedTest:
    """The approximate-randomisation test of the F1 difference row − reference (see the module docstring)."""
    truth, ours, theirs = row.aligned(reference)
    if len(truth) == 0:
        return PairedTest(float("nan"), float("nan"), 0, float("nan"))
    difference = weighted_f1(truth, ours, row.n_classes) - weighted_f1(truth, theirs, row.n_classes)
    if np.array_equal(ours, theirs):
        return PairedTest(difference, 1.0, len(truth), 0.0)

    def statistic(a: np.ndarray, b: np.ndarray) -> float:
        return weighted_f1(truth, a, row.n_classes) - weighted_f1(truth, b, row.n_classes)

    result = stats.permutation_test(
        (ours, theirs),
        statistic,
        permutation_type="samples",
        vectorized=False,
        n_resamples=PERMUTATION_RESAMPLES,
        alternative="two-sided",
        rng=np.random.default_rng(SEED),
    )
    return PairedTest(difference, float(result.pvalue), len(truth), float(np.std(result.null_distribution, ddof=1)))


def minimum_detectable_effect(se: float, alpha: float = ALPHA, power: float = POWER) -> float:
    """The smallest true difference a two-sided test at ``alpha`` resolves with probability ``power`` when the
    difference's standard error is ``se``: ``(z(1 − alpha/2) + z(power)) · se``; NaN without variance."""
    if not se > 0:
        return float("nan")
    return float((stats.norm.ppf(1 - alpha / 2) + stats.norm.ppf(power)) * se)


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values (NaNs stay NaN and are not counted)."""
    valid = [(p, k) for k, p in enumerate(p_values) if not np.isnan(p)]
    adjusted = [float("nan")] * len(p_values)
    running = 0.0
    for rank, (p, k) in enumerate(sorted(valid)):
        running = max(running, min(1.0, (len(valid) - rank) * p))
        adjusted[k] = running
    return adjusted


@dataclass(frozen=True)
class RowStats:
    """What the tables print beside mean ± std: pooled F1 with its CI, n, and the paired comparison."""

    n: int
    f1: float
    ci_low: float
    ci_high: float
    is_reference: bool = False
    delta: float = float("nan")  # F1 row − reference (pooled, 0..1)
    p: float = float("nan")
    p_holm: float = float("nan")
    mde: float = float("nan")  # the smallest F1 difference these pairs resolve (0..1; module docstring)

    @property
    def verdict(self) -> str:
        if self.is_reference:
            return "reference"
        if np.isnan(self.p_holm):
            return "no reference"
        if self.p_holm >= ALPHA:
            return "not resolved"
        return "better" if self.delta > 0 else "worse"


def table_stats(rows: Mapping[str, Predictions], reference: str | None) -> dict[str, RowStats]:
    """Every row's statistics; the paired tests against ``reference`` are Holm-corrected together."""
    out: dict[str, RowStats] = {}
    tests: dict[str, PairedTest] = {}
    for label, predictions in rows.items():
        if len(predictions) == 0:
            continue
        f1, low, high = f1_interval(predictions)
        out[label] = RowStats(len(predictions), f1, low, high, is_reference=label == reference)
        if reference in rows and label != reference and len(rows[reference]):
            tests[label] = paired_test(predictions, rows[reference])
    adjusted = dict(zip(tests, holm([t.p for t in tests.values()]), strict=True))
    family_alpha = ALPHA / max(1, sum(not np.isnan(t.p) for t in tests.values()))  # Holm's first, strictest step
    for label, test in tests.items():
        mde = minimum_detectable_effect(test.se, family_alpha)
        out[label] = replace(out[label], delta=test.delta, p=test.p, p_holm=adjusted[label], mde=mde)
    return out
