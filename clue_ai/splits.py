"""Train/test splits that every method shares.

For a seed, the split is a stratified 80/20 partition of each class (scikit-learn's
``train_test_split`` with ``stratify``), drawn with a random state derived from the dataset's
fingerprint and the seed. The same (dataset content, seed) therefore always gives the same split,
whichever method, process or machine asks for it.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sklearn.model_selection import train_test_split

from clue_ai.errors import ConfigError
from clue_ai.settings import DEFAULT_TEST_SIZE


@dataclass(frozen=True)
class Split:
    """Episode ids of one seed's train and test sets."""

    seed: int
    train: tuple[str, ...]
    test: tuple[str, ...]


def split_random_state(fingerprint: str, seed: int) -> int:
    """A 32-bit random state that depends only on the dataset content and the seed."""
    digest = hashlib.sha256(f"{fingerprint}:{int(seed)}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def stratified_split(
    ids: Sequence[str], labels: Sequence[str], fingerprint: str, seed: int, test_size: float = DEFAULT_TEST_SIZE
) -> Split:
    """The stratified per-class ``1 - test_size`` / ``test_size`` split for ``seed``."""
    if len(ids) != len(labels):
        raise ConfigError(f"{len(ids)} episode ids but {len(labels)} labels")
    if not 0.0 < test_size < 1.0:
        raise ConfigError(f"test_size must be between 0 and 1, got {test_size}")
    counts = Counter(labels)
    too_small = sorted(c for c, n in counts.items() if n < 2)
    if too_small:
        raise ConfigError(f"classes {too_small} have fewer than 2 episodes: a stratified split needs 2 per class")
    order = sorted(range(len(ids)), key=lambda i: ids[i])
    sorted_ids = [ids[i] for i in order]
    sorted_labels = [labels[i] for i in order]
    n_test = max(len(counts), round(test_size * len(ids)))
    if len(ids) - n_test < len(counts):
        raise ConfigError(f"{len(ids)} episodes are too few to split {len(counts)} classes into train and test")
    train, test = train_test_split(
        sorted_ids,
        test_size=n_test,
        stratify=sorted_labels,
        random_state=split_random_state(fingerprint, seed),
    )
    return Split(seed=int(seed), train=tuple(sorted(train)), test=tuple(sorted(test)))


def dataset_split(dataset: Any, seed: int, test_size: float = DEFAULT_TEST_SIZE) -> Split:
    """The seed's stratified split of a dataset (anything with ``ids``, ``labels`` and ``fingerprint``), as every
    run, tuning study and ``clue-ai train`` takes it."""
    return stratified_split(dataset.ids, dataset.labels, dataset.fingerprint, seed, test_size)
