"""Splits are deterministic and stratified; metrics match hand-computed values."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from clue_ai.errors import ConfigError
from clue_ai.metrics import aggregate, mean_confusion, score
from clue_ai.splits import stratified_split

PAPER_COUNTS = {"SAFE": 68, "LOC": 22, "DIS": 41, "EUA": 33, "OTA": 18, "SPC": 43, "FCA": 24}


def paper_like() -> tuple[list[str], list[str]]:
    ids, labels = [], []
    for label, n in PAPER_COUNTS.items():
        ids += [f"{label.lower()}-{k:03d}" for k in range(n)]
        labels += [label] * n
    return ids, labels


def test_split_is_stratified_80_20_per_class():
    ids, labels = paper_like()
    split = stratified_split(ids, labels, "sha256:abc", seed=3)
    label_of = dict(zip(ids, labels, strict=True))
    test_counts = Counter(label_of[i] for i in split.test)
    assert len(split.test) == 50 and len(split.train) == 199
    assert set(split.train).isdisjoint(split.test) and set(split.train) | set(split.test) == set(ids)
    for label, n in PAPER_COUNTS.items():
        assert abs(test_counts[label] - 0.2 * n) < 1, (label, test_counts[label])


def test_split_depends_only_on_fingerprint_and_seed():
    ids, labels = paper_like()
    a = stratified_split(ids, labels, "sha256:abc", seed=1)
    shuffled = np.random.default_rng(0).permutation(len(ids))
    b = stratified_split([ids[i] for i in shuffled], [labels[i] for i in shuffled], "sha256:abc", seed=1)
    assert a == b  # input order does not matter
    assert stratified_split(ids, labels, "sha256:abc", seed=2).test != a.test
    assert stratified_split(ids, labels, "sha256:other", seed=1).test != a.test


def test_split_rejects_classes_too_small():
    with pytest.raises(ConfigError, match=r"classes \['B'\] have fewer than 2"):
        stratified_split(["a", "b", "c"], ["A", "A", "B"], "f", 0)


def test_weighted_scores_match_hand_computation():
    y_true = ["A", "A", "A", "B", "B", "C"]
    y_pred = ["A", "A", "B", "B", "C", "C"]
    s = score(y_true, y_pred, ["A", "B", "C"])
    # per class: A p=1 r=2/3; B p=1/2 r=1/2; C p=1/2 r=1 ; supports 3, 2, 1
    f_a, f_b, f_c = 0.8, 0.5, 2 / 3
    assert s.precision == pytest.approx((3 * 1 + 2 * 0.5 + 1 * 0.5) / 6)
    assert s.recall == pytest.approx((3 * 2 / 3 + 2 * 0.5 + 1 * 1) / 6)
    assert s.f1 == pytest.approx((3 * f_a + 2 * f_b + 1 * f_c) / 6)
    assert s.accuracy == pytest.approx(4 / 6)
    np.testing.assert_allclose(s.confusion, [[2 / 3, 1 / 3, 0], [0, 0.5, 0.5], [0, 0, 1]])
    assert s.per_class["B"] == {"precision": 0.5, "recall": 0.5, "f1": 0.5, "support": 2}
    assert s.summary()["f1_C"] == pytest.approx(f_c)


def test_absent_class_row_is_zero_and_never_predicted_class_scores_zero():
    s = score(["A", "A"], ["A", "B"], ["A", "B", "C"])
    np.testing.assert_allclose(s.confusion, [[0.5, 0.5, 0], [0, 0, 0], [0, 0, 0]])
    assert s.per_class["B"]["precision"] == 0.0


def test_score_rejects_unknown_labels():
    with pytest.raises(ConfigError, match=r"labels \['Z'\]"):
        score(["A"], ["Z"], ["A", "B"])


def test_aggregate_mean_and_sample_std():
    runs = [{"f1": 0.9, "precision": 1.0}, {"f1": 0.7, "precision": 0.8}, {"f1": 0.8}]
    agg = aggregate(runs)
    assert set(agg) == {"f1"}  # only metrics every run has
    assert agg["f1"].mean == pytest.approx(0.8) and agg["f1"].std == pytest.approx(0.1) and agg["f1"].n == 3
    assert aggregate([{"f1": 0.5}])["f1"].std == 0.0
    np.testing.assert_allclose(mean_confusion([np.eye(2), np.ones((2, 2))]), [[1, 0.5], [0.5, 1]])
