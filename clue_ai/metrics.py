"""Scores as the paper reports them: weighted precision, recall and F1, with seed aggregation; and failure detection's.

Weighted averages weight each class by its support in the test set (scikit-learn's
``average="weighted"``); a class never predicted scores 0 precision rather than raising.
Across seeds, results are reported as mean ± sample standard deviation (``ddof=1``).

Detection (:func:`detection_scores`) scores each episode's *failure score* — the summed probability of
every class but the normal one — against normal (0) / failure (1): the failure class's F1 and the
balanced accuracy of the decision ``score ≥`` :data:`FAILURE_THRESHOLD`, and the AUROC of the score.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.metrics import (
    accuracy_score,
    balanced_accuracy_score,
    confusion_matrix,
    f1_score,
    precision_recall_fscore_support,
    roc_auc_score,
)

from clue_ai.errors import ConfigError


@dataclass(frozen=True)
class Scores:
    """One run's scores on its test set."""

    precision: float
    recall: float
    f1: float
    accuracy: float
    per_class: dict[str, dict[str, float]] = field(default_factory=dict)
    confusion: np.ndarray | None = None  # row-normalised, rows = true class

    def summary(self) -> dict[str, float]:
        """The flat metrics that are logged and aggregated (per-class F1 included)."""
        flat = {"precision": self.precision, "recall": self.recall, "f1": self.f1, "accuracy": self.accuracy}
        flat.update({f"f1_{name}": stats["f1"] for name, stats in self.per_class.items()})
        return flat


def score(y_true: Sequence[str], y_pred: Sequence[str], classes: Sequence[str]) -> Scores:
    """Weighted P/R/F1, accuracy, per-class report and row-normalised confusion matrix."""
    classes = list(classes)
    unknown = sorted((set(y_true) | set(y_pred)) - set(classes))
    if unknown:
        raise ConfigError(f"labels {unknown} are not among the classes {classes}")
    if len(y_true) != len(y_pred) or not len(y_true):
        raise ConfigError(f"need equally many true and predicted labels, got {len(y_true)} and {len(y_pred)}")
    precision, recall, f1, _ = precision_recall_fscore_support(
        y_true, y_pred, labels=classes, average="weighted", zero_division=0
    )
    p_c, r_c, f_c, support = precision_recall_fscore_support(
        y_true, y_pred, labels=classes, average=None, zero_division=0
    )
    per_class = {
        name: {"precision": float(p), "recall": float(r), "f1": float(f), "support": int(s)}
        for name, p, r, f, s in zip(classes, p_c, r_c, f_c, support, strict=True)
    }
    counts = confusion_matrix(y_true, y_pred, labels=classes)
    rows = counts.sum(axis=1, keepdims=True)
    confusion = np.divide(counts, rows, out=np.zeros(counts.shape, dtype=float), where=rows > 0)
    return Scores(
        precision=float(precision),
        recall=float(recall),
        f1=float(f1),
        accuracy=float(accuracy_score(y_true, y_pred)),
        per_class=per_class,
        confusion=confusion,
    )


FAILURE_THRESHOLD = 0.5
"""An episode is decided a failure when its failure score (1 − p(normal)) is at least this: the normal class's
probability at most one half. A 7-class argmax may disagree (p(SAFE) = 0.4 with six anomalies at 0.1 each is
argmax SAFE, but a failure here): detection asks whether anything went wrong, not which class won."""


def detection_scores(failure: np.ndarray, score: np.ndarray) -> dict[str, float]:
    """Failure-class F1, balanced accuracy (at :data:`FAILURE_THRESHOLD`) and AUROC of the failure ``score``
    against the truth ``failure`` (1 = failure, 0 = normal); AUROC is NaN when only one of the two occurs."""
    failure = np.asarray(failure, dtype=np.int64)
    decided = (np.asarray(score) >= FAILURE_THRESHOLD).astype(np.int64)
    both = len(np.unique(failure)) == 2
    return {
        "failure_f1": float(f1_score(failure, decided, pos_label=1, zero_division=0)),
        "balanced_accuracy": float(balanced_accuracy_score(failure, decided))
        if both
        else float(np.mean(decided == failure)),
        "auroc": float(roc_auc_score(failure, score)) if both else float("nan"),
    }


@dataclass(frozen=True)
class MeanStd:
    mean: float
    std: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean:.4f} ± {self.std:.4f}"


def aggregate(runs: Sequence[Mapping[str, float]]) -> dict[str, MeanStd]:
    """Mean ± sample std (``ddof=1``; 0 for a single run) of each metric present in every run."""
    if not runs:
        raise ConfigError("cannot aggregate zero runs")
    keys = [k for k in runs[0] if all(k in run for run in runs)]
    out = {}
    for key in keys:
        values = np.array([float(run[key]) for run in runs])
        std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        out[key] = MeanStd(float(values.mean()), std, len(values))
    return out


def mean_confusion(matrices: Sequence[np.ndarray]) -> np.ndarray:
    """Element-wise mean of row-normalised confusion matrices over seeds."""
    return np.mean(np.stack(matrices), axis=0)
