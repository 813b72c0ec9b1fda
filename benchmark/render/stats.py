"""The statistics every table and figure prints, from the per-episode predictions each run recorded.

What is computed, with scipy.stats (nothing hand-rolled but the weighted F1 itself and Holm's step):

* **n** — the test predictions pooled over a row's seeds (seeds × test episodes).
* **95 % CI** of the pooled weighted F1: a percentile bootstrap over the pooled predictions
  (``scipy.stats.bootstrap``, paired truth/prediction resampling, 2 000 resamples, seeded; a detection
  AUROC's over the resamples that hold both normal and failure episodes).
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
  difference of the MDE is resolved with about 80 % power whatever the other rows (simulated: 72–78 %;
  the normal approximation is a little generous: docs/benchmark.md, Statistics); a row that
  predicts every pair as the reference does has no variance to size it from (no MDE).
* **SE over episodes** beside each paired test (the CSV's ``se_episodes_<metric>``) — the difference's standard
  error when the *test episodes* are the sampling unit: a paired bootstrap over the distinct episodes the pairs
  test, each drawn episode bringing every seed's prediction of it (2 000 resamples, seeded). The permutation test
  swaps each (seed, episode) pair on its own, so it answers "do the rows differ on these test sets"; an episode
  that several seeds test is one draw of the simulator's episodes, not several, and a claim about *new* episodes
  (pooled dataset draws: ``bench pool``) needs this SE. Measured on the standard reports it is 1.0–1.5
  times the test's (docs/benchmark.md); the table's note gives the median ratio.

The same machinery scores failure *detection* (a ``task: detection`` spec): a :class:`Statistic` of the
pooled (truth, values) pairs plugs in — the weighted F1 of predicted classes by default, or a detection
metric of the failure scores (:data:`DETECTION`: failure-class F1, balanced accuracy, AUROC, vectorised
over resamples; AUROC by ranks, equal to scikit-learn's) — and every table metric is its own Holm family.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np
from scipy import stats

from benchmark.records import failure_score, prediction_rows
from clue_ai.metrics import FAILURE_THRESHOLD

ALPHA = 0.05
POWER = 0.8  # of the minimum detectable effect
BOOTSTRAP_RESAMPLES = 2000
PERMUTATION_RESAMPLES = 5000
SEED = 0


@dataclass(frozen=True)
class Predictions:
    """A row's clean test predictions pooled over seeds, keyed by (seed, episode)."""

    keys: tuple[tuple[int, str], ...]
    truth: np.ndarray  # class indices (detection: 1 = failure, 0 = normal)
    predicted: np.ndarray  # class indices (detection: failure scores)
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
            np.array([theirs[self.keys[k]] for k in shared], dtype=self.predicted.dtype),
        )


def _pooled(
    csv_by_seed: Mapping[int, bytes],
    noise_p: float,
    truth_of: Callable[[dict[str, str]], int],
    value_of: Callable[[dict[str, str]], Any],
    dtype: type,
    n_classes: int,
) -> Predictions:
    keys, truth, values = [], [], []
    for seed in sorted(csv_by_seed):
        for row in prediction_rows(csv_by_seed[seed], noise_p):
            keys.append((seed, row["episode"]))
            truth.append(truth_of(row))
            values.append(value_of(row))
    return Predictions(tuple(keys), np.array(truth, dtype=np.int64), np.array(values, dtype=dtype), n_classes)


def parse_predictions(csv_by_seed: Mapping[int, bytes], classes: Sequence[str], noise_p: float = 0.0) -> Predictions:
    """Pool the ``predictions.csv`` artifacts of a row's runs (seed → bytes) at one noise level."""
    index = {c: k for k, c in enumerate(classes)}
    return _pooled(
        csv_by_seed, noise_p, lambda r: index[r["label"]], lambda r: index[r["predicted"]], np.int64, len(classes)
    )


def parse_detection(csv_by_seed: Mapping[int, bytes], normal: str, noise_p: float = 0.0) -> Predictions:
    """The same pooled rows as normal (0) / failure (1) truth and each episode's failure score
    (:func:`benchmark.records.failure_score`: the summed probability of every class but ``normal``)."""
    return _pooled(
        csv_by_seed, noise_p, lambda r: int(r["label"] != normal), lambda r: failure_score(r, normal), np.float64, 2
    )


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


def failure_f1(failure: np.ndarray, score: np.ndarray, axis: int = -1) -> np.ndarray:
    """The failure class's F1 of the decision ``score ≥ FAILURE_THRESHOLD`` (0 without any failure decided or true),
    along ``axis`` of batched arrays."""
    decided, failure = score >= FAILURE_THRESHOLD, np.broadcast_to(failure.astype(bool), score.shape)
    tp = np.sum(decided & failure, axis=axis)
    wrong = np.sum(decided != failure, axis=axis)
    return np.divide(2.0 * tp, 2 * tp + wrong, out=np.zeros(np.shape(tp)), where=2 * tp + wrong > 0)


def balanced_accuracy(failure: np.ndarray, score: np.ndarray, axis: int = -1) -> np.ndarray:
    """The mean of the failure and normal recalls of the decision (of the one present, when one is absent)."""
    decided, failure = score >= FAILURE_THRESHOLD, np.broadcast_to(failure.astype(bool), score.shape)
    recalls = []
    for truth, decision in ((failure, decided), (~failure, ~decided)):
        support = np.sum(truth, axis=axis)
        recall = np.divide(
            np.sum(truth & decision, axis=axis), support, out=np.zeros(np.shape(support)), where=support > 0
        )
        recalls.append((recall, support > 0))
    (tpr, has_failure), (tnr, has_normal) = recalls
    return (tpr * has_failure + tnr * has_normal) / (has_failure.astype(int) + has_normal)


def auroc(failure: np.ndarray, score: np.ndarray, axis: int = -1) -> np.ndarray:
    """The area under the ROC curve of ``score`` (ties count one half: the Mann–Whitney U over n₁n₀), by ranks;
    NaN when only one of normal and failure occurs."""
    failure = np.broadcast_to(failure.astype(bool), score.shape)
    ranks = stats.rankdata(score, axis=axis)
    positives = np.sum(failure, axis=axis)
    negatives = np.shape(score)[axis] - positives
    u = np.sum(ranks * failure, axis=axis) - positives * (positives + 1) / 2
    pairs = positives * negatives
    return np.divide(u, pairs, out=np.full(np.shape(u), np.nan), where=pairs > 0)


@dataclass(frozen=True)
class Statistic:
    """What a table row is scored by, of its pooled (truth, values) pairs.

    ``function(truth, values)`` gives the value; with ``vectorized`` it takes ``axis`` and batched arrays
    (scipy's resamples along the leading axes), which the bootstrap and the permutation test use.
    """

    function: Callable[..., Any]
    vectorized: bool = False

    def __call__(self, truth: np.ndarray, values: np.ndarray) -> float:
        return float(self.function(truth, values))


def identification(n_classes: int) -> Statistic:
    """The weighted F1 of predicted classes (an identification table's)."""
    return Statistic(partial(weighted_f1, n_classes=n_classes))


DETECTION = {
    "failure_f1": Statistic(failure_f1, vectorized=True),
    "balanced_accuracy": Statistic(balanced_accuracy, vectorized=True),
    "auroc": Statistic(auroc, vectorized=True),
}
"""A detection table's statistics of (failure truth, failure score), by metric name."""


def constant_failure(truth: np.ndarray) -> dict[str, float]:
    """What predicting "failure" for every episode scores on the normal (0) / failure (1) ``truth``: failure F1
    ``2 s / (1 + s)`` for a failure share ``s`` (precision ``s``, recall 1), balanced accuracy and AUROC ½."""
    share = float(np.mean(truth)) if len(truth) else float("nan")
    return {"failure_f1": 2 * share / (1 + share), "balanced_accuracy": 0.5, "auroc": 0.5}


def interval(predictions: Predictions, statistic: Statistic | None = None) -> tuple[float, float, float]:
    """(pooled statistic, CI low, CI high), by default the weighted F1; a degenerate sample gives a zero-width
    interval."""
    statistic = statistic or identification(predictions.n_classes)
    point = statistic(predictions.truth, predictions.predicted)
    if len(predictions) < 2:
        return point, point, point
    result = stats.bootstrap(
        (predictions.truth, predictions.predicted),
        statistic.function,
        paired=True,
        vectorized=statistic.vectorized,
        n_resamples=BOOTSTRAP_RESAMPLES,
        method="percentile",
        rng=np.random.default_rng(SEED),
    )
    low, high = result.confidence_interval
    if np.isnan(low) and np.isfinite(result.bootstrap_distribution).any():
        # AUROC is undefined on a resample without a normal (or failure) episode: the interval is that of the
        # resamples holding both (the same percentiles of the rest; a weighted F1 is never NaN)
        low, high = np.nanpercentile(result.bootstrap_distribution, [50 * ALPHA, 100 - 50 * ALPHA])
    return point, float(low), float(high)


@dataclass(frozen=True)
class PairedTest:
    """A row against the reference over the (seed, episode) pairs both predicted."""

    delta: float  # pooled statistic (F1) row − reference
    p: float  # two-sided
    pairs: int
    se: float  # the difference's standard error under no difference (its permutation distribution's SD)
    se_episodes: float = float("nan")  # its standard error over test episodes (episode_standard_error)


def paired_test(row: Predictions, reference: Predictions, statistic: Statistic | None = None) -> PairedTest:
    """The approximate-randomisation test of the difference row − reference in the statistic (by default the
    weighted F1; see the module docstring)."""
    statistic = statistic or identification(row.n_classes)
    truth, ours, theirs = row.aligned(reference)
    if len(truth) == 0:
        return PairedTest(float("nan"), float("nan"), 0, float("nan"))
    difference = statistic(truth, ours) - statistic(truth, theirs)
    if np.array_equal(ours, theirs):
        return PairedTest(difference, 1.0, len(truth), 0.0, 0.0)

    def swapped(a: np.ndarray, b: np.ndarray, **axis: int) -> Any:
        return statistic.function(truth, a, **axis) - statistic.function(truth, b, **axis)

    result = stats.permutation_test(
        (ours, theirs),
        swapped,
        permutation_type="samples",
        vectorized=statistic.vectorized,
        n_resamples=PERMUTATION_RESAMPLES,
        alternative="two-sided",
        rng=np.random.default_rng(SEED),
    )
    se, se_episodes = float(np.std(result.null_distribution, ddof=1)), episode_standard_error(row, reference, statistic)
    return PairedTest(difference, float(result.pvalue), len(truth), se, se_episodes)


def episode_standard_error(row: Predictions, reference: Predictions, statistic: Statistic | None = None) -> float:
    """The SD of the paired difference row − reference over bootstrap resamples of the distinct test episodes the
    two rows share, each drawn episode bringing all its (seed, episode) pairs as often as it is drawn (module
    docstring); resamples on which the statistic is undefined (an AUROC without both classes) are left out. NaN
    with fewer than two episodes."""
    statistic = statistic or identification(row.n_classes)
    truth, ours, theirs = row.aligned(reference)
    shared = set(reference.keys)  # the pairs ``aligned`` keeps, in its order; a key is (seed, episode)
    episodes = np.unique([key[1] for key in row.keys if key in shared], return_inverse=True)[1]
    count = int(episodes.max()) + 1 if len(episodes) else 0
    if count < 2:
        return float("nan")
    rng = np.random.default_rng(SEED)
    differences = np.empty(BOOTSTRAP_RESAMPLES)
    for k in range(BOOTSTRAP_RESAMPLES):
        drawn = np.bincount(rng.integers(0, count, count), minlength=count)
        pick = np.repeat(np.arange(len(truth)), drawn[episodes])
        differences[k] = statistic(truth[pick], ours[pick]) - statistic(truth[pick], theirs[pick])
    return float(np.nanstd(differences, ddof=1))


def _z_sum(alpha: float, power: float) -> float:
    return float(stats.norm.ppf(1 - alpha / 2) + stats.norm.ppf(power))


def minimum_detectable_effect(se: float, alpha: float = ALPHA, power: float = POWER) -> float:
    """The smallest true difference a two-sided test at ``alpha`` resolves with probability ``power`` when the
    difference's standard error is ``se``: ``(z(1 − alpha/2) + z(power)) · se``; NaN without variance."""
    if not se > 0:
        return float("nan")
    return _z_sum(alpha, power) * se


def standard_error_of(mde: float, alpha: float = ALPHA, power: float = POWER) -> float:
    """The standard error an MDE was sized from (the inverse of :func:`minimum_detectable_effect`), so that a
    rendered table's MDE column gives back its tests' standard errors; NaN without one."""
    return mde / _z_sum(alpha, power) if mde > 0 else float("nan")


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
    """What the tables print beside mean ± std: the pooled statistic (F1) with its CI, n, and the paired comparison."""

    n: int
    value: float  # the pooled statistic (0..1)
    ci_low: float
    ci_high: float
    is_reference: bool = False
    delta: float = float("nan")  # row − reference (pooled, 0..1)
    p: float = float("nan")
    p_holm: float = float("nan")
    mde: float = float("nan")  # the smallest difference these pairs resolve (0..1; module docstring)
    se: float = float("nan")  # the paired test's standard error (0..1)
    se_episodes: float = float("nan")  # the difference's standard error over test episodes (0..1)

    @property
    def verdict(self) -> str:
        if self.is_reference:
            return "reference"
        if np.isnan(self.p_holm):
            return "no reference"
        if self.p_holm >= ALPHA:
            return "not resolved"
        return "better" if self.delta > 0 else "worse"


def table_stats(
    rows: Mapping[str, Predictions], reference: str | None, statistic: Statistic | None = None
) -> dict[str, RowStats]:
    """Every row's statistics (by default of the weighted F1); the paired tests against ``reference`` are
    Holm-corrected together."""
    out: dict[str, RowStats] = {}
    tests: dict[str, PairedTest] = {}
    for label, predictions in rows.items():
        if len(predictions) == 0:
            continue
        value, low, high = interval(predictions, statistic)
        out[label] = RowStats(len(predictions), value, low, high, is_reference=label == reference)
        if reference in rows and label != reference and len(rows[reference]):
            tests[label] = paired_test(predictions, rows[reference], statistic)
    adjusted = dict(zip(tests, holm([t.p for t in tests.values()]), strict=True))
    family_alpha = ALPHA / max(1, sum(not np.isnan(t.p) for t in tests.values()))  # Holm's first, strictest step
    for label, test in tests.items():
        mde = minimum_detectable_effect(test.se, family_alpha)
        tested = {"delta": test.delta, "p": test.p, "p_holm": adjusted[label], "mde": mde, "se": test.se}
        out[label] = replace(out[label], **tested, se_episodes=test.se_episodes)
    return out
