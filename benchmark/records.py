"""What a recorded run holds, by name: shared by the executor that writes records and the renderer that reads them."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator

import numpy as np

from clue_ai.metrics import detection_scores


def noise_key(p: float) -> str:
    """The metric prefix of the scores at pixel-dropout level ``p`` (levels are hundredths: spec validation)."""
    return f"noise_{p:.2f}"


def noise_label(p: float) -> str:
    """A noise table's row name for level ``p``: ``p = 0.2``, or ``p = 0.05`` where one decimal would round."""
    return f"p = {p:.1f}" if abs(round(p, 1) - p) < 1e-9 else f"p = {p:.2f}"


def detection_key(metric: str) -> str:
    """The recorded name of a detection metric (``auroc`` → ``detection_auroc``)."""
    return f"detection_{metric}"


def run_seconds(run) -> float:
    """A run's whole duration from its MLflow start and end times."""
    return (run.info.end_time - run.info.start_time) / 1000.0


def recurring_seconds(seconds: float, extract_seconds: float) -> float:
    """What a variant's other seeds pay again of one run's seconds: all but the training features it extracted
    (the first seed on a backbone extracts them, the others read them from the feature store)."""
    return max(seconds - extract_seconds, 0.0)


def prediction_rows(predictions_csv: bytes, noise_p: float | None = None) -> Iterator[dict[str, str]]:
    """The rows of a run's ``predictions.csv`` (every noise level, or those at ``noise_p``)."""
    for row in csv.DictReader(io.StringIO(predictions_csv.decode())):
        if noise_p is None or abs(float(row["noise_p"]) - noise_p) <= 1e-9:
            yield row


def recorded_classes(predictions_csv: bytes) -> list[str]:
    """The scoring classes of a run's ``predictions.csv``, in its columns' order (``p_<class>``)."""
    header = predictions_csv.decode().splitlines()[0].split(",")
    return [c.removeprefix("p_") for c in header if c.startswith("p_")]


def failure_score(row: dict[str, str], normal: str) -> float:
    """An episode's failure score: the summed probability of every scoring class but ``normal``."""
    return sum(float(v) for k, v in row.items() if k.startswith("p_") and k != f"p_{normal}")


def detection_metrics(predictions_csv: bytes, normal: str) -> dict[str, float]:
    """A run's detection metrics from its ``predictions.csv``, as recorded in MLflow: the clean level's as
    ``detection_<metric>``, every level's as ``noise_<p>/detection_<metric>``."""
    by_level: dict[float, list[tuple[int, float]]] = {}
    for row in prediction_rows(predictions_csv):
        by_level.setdefault(float(row["noise_p"]), []).append((int(row["label"] != normal), failure_score(row, normal)))
    metrics: dict[str, float] = {}
    for p, pairs in by_level.items():
        truth, score = (np.array(column) for column in zip(*pairs, strict=True))
        scores = {detection_key(m): v for m, v in detection_scores(truth, score).items()}
        if p == 0:
            metrics.update(scores)
        metrics.update({f"{noise_key(p)}/{name}": v for name, v in scores.items()})
    return metrics
