"""Whether a fitted method learned the synthetic scenes, and if not, why: columns out of order, or no learning.

A method's probability columns follow ``ctx.classes``; a plugin that returns a scikit-learn estimator's
columns (sorted labels) or any other order passes every shape check while scoring at chance. On the
scenes it was trained on, each class has cues a method reading any stream can pick up, so its
training accuracy must be at least twice chance. When it is not, the best one-to-one assignment of
columns to classes (Hungarian, on the confusion of argmax columns) tells a permutation — which then
is the failure reported, with the expected order — from a method that ignores its input.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from clue_ai.data.episode import Episode

BEATS_CHANCE = 2.0
"""Training accuracy needed, as a multiple of chance (1 / the number of classes trained on)."""
PERMUTED = 0.5
"""Training accuracy a permutation of the columns must reach to be the diagnosis: the best assignment of a
method that learned nothing reaches well above chance by luck alone, on a couple of dozen episodes."""


def learning_problem(
    proba: np.ndarray, episodes: Sequence[Episode], classes: Sequence[str], streams: Sequence[str]
) -> tuple[str, str] | None:
    """(kind, detail) of what is wrong with ``proba`` on the training ``episodes``; None when the method learned.

    ``kind`` is ``"column order"`` (a permutation of the columns would have been right) or ``"beats chance"``.
    """
    classes = list(classes)
    trained = sorted({e.label for e in episodes}, key=classes.index)
    truth = np.array([classes.index(e.label) for e in episodes])
    chosen = np.argmax(proba, axis=1)
    accuracy = float(np.mean(chosen == truth))
    chance = 1 / len(trained)
    needed = min(1.0, BEATS_CHANCE * chance)
    if accuracy >= needed:
        return None
    confusion = np.zeros((len(classes), len(classes)))
    np.add.at(confusion, (truth, chosen), 1)
    rows, columns = linear_sum_assignment(confusion, maximize=True)
    permuted = confusion[rows, columns].sum() / len(episodes)
    if permuted >= max(needed, PERMUTED):
        moved = [
            f"{classes[r]} in column {c}" for r, c in zip(rows, columns, strict=True) if r != c and confusion[r, c]
        ]
        return "column order", (
            f"accuracy {accuracy:.2f}, but {permuted:.2f} with {', '.join(moved)}: the columns of predict_proba "
            f"must follow ctx.classes {classes}, with a zero column for a class without training episodes "
            "(self.align_proba(estimator.predict_proba(X), estimator.classes_) orders a scikit-learn estimator's)"
        )
    uses = ", ".join(streams) or "no streams"
    return "beats chance", (
        f"accuracy {accuracy:.2f} on the {len(episodes)} separable synthetic episodes it was trained on, below "
        f"{needed:.2f} ({BEATS_CHANCE:g} x chance, {chance:.2f}): the method does not learn from its input "
        f"(it declares {uses})"
    )
