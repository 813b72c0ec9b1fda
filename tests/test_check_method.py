"""``clue_ai.testing.check_method``: the built-in methods pass it; broken methods fail it, naming the check."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from clue_ai.errors import MethodContractError
from clue_ai.methods import Method, available_methods
from clue_ai.methods.state import estimator_state, rebuild_estimator
from clue_ai.preprocess import NoisyFrames, visual_frames
from clue_ai.testing import MethodCheckFailed, check_method
from clue_ai.testing.scenes import CLASSES

QUICK = {
    "clue-ai": {"backbone": "alexnet", "pretrained": "random", "epochs": 6, "hidden": 16, "fusion_hidden": 16,
                "lr": 2e-2, "batch_size": 8},
    "ipca-hmm": {"audio_weight": 0.5, "n_components": 8, "covariance_type": "spherical",
                 "audio_params": {"epochs": 2, "batch_size": 8}},
    "violet-lstm": {"epochs": 5, "parse_size": 32},
}  # fmt: skip


def test_every_registered_method_is_covered():
    assert set(QUICK) <= set(available_methods())


@pytest.mark.parametrize("name", sorted(QUICK))
def test_registered_methods_pass(name, tmp_path):
    check_method(name, QUICK[name], workdir=tmp_path)


class _Pixels(Method):
    """Mean colour of the sampled frames → nearest class mean: a small, honest frame-reading method."""

    name = "test-pixels"

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")

    @property
    def modalities(self) -> tuple[str, ...]:
        return ("frames",)

    def _colour(self, episodes, ctx) -> np.ndarray:
        return np.stack([visual_frames(e, ctx.preprocess)[1].mean(axis=(0, 1, 2)) for e in episodes])

    def _fit(self, train, ctx) -> None:
        colours, labels = self._colour(train, ctx), np.array([e.label for e in train])
        far = np.full(colours.shape[1], np.inf)  # a class without training episodes: never the nearest
        self.means_ = np.stack([colours[labels == c].mean(axis=0) if (labels == c).any() else far for c in ctx.classes])

    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        distance = np.linalg.norm(self._colour(episodes, ctx)[:, None] - self.means_[None], axis=2)
        weights = np.exp(-(distance - distance.min(axis=1, keepdims=True)))
        return weights / weights.sum(axis=1, keepdims=True)


class _Unnormalised(_Pixels):
    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        return super()._predict_proba(episodes, ctx) * 2


class _IgnoresNoise(_Pixels):
    def _colour(self, episodes, ctx) -> np.ndarray:  # reads the clean recording behind the noisy view
        clean = [e if not isinstance(e.frames, NoisyFrames) else _clean(e) for e in episodes]
        return super()._colour(clean, ctx)


class _Random(_Pixels):
    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        proba = np.random.default_rng().random((len(episodes), len(self.classes_)))
        return proba / proba.sum(axis=1, keepdims=True)


class _Sklearn(_Pixels):
    """The natural scikit-learn wrapper, its columns mapped onto ``ctx.classes`` by ``align_proba``."""

    def _colour(self, episodes, ctx) -> np.ndarray:  # mean colours of a 4 x 4 grid over the last sampled frame
        cell = ctx.preprocess.image_size // 4
        grids = [visual_frames(e, ctx.preprocess)[1][-1].reshape(4, cell, 4, cell, 3) for e in episodes]
        return np.stack([grid.mean(axis=(1, 3)).ravel() for grid in grids])

    def _fit(self, train, ctx) -> None:
        self.model_ = make_pipeline(StandardScaler(), LogisticRegression()).fit(
            self._colour(train, ctx), [e.label for e in train]
        )

    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        return self.align_proba(self.model_.predict_proba(self._colour(episodes, ctx)), self.model_.classes_)

    def _state(self) -> dict:  # a saved model is data: the pipeline's two estimators by their arrays
        scaler, logistic = self.model_.named_steps["standardscaler"], self.model_.named_steps["logisticregression"]
        return {
            "scaler": estimator_state(scaler, ("mean_", "scale_", "var_", "n_features_in_", "n_samples_seen_")),
            "logistic": estimator_state(logistic, ("coef_", "intercept_", "classes_", "n_features_in_", "n_iter_")),
        }

    def _from_state(self, state: dict) -> None:
        self.model_ = make_pipeline(
            rebuild_estimator(StandardScaler, state["scaler"], "scaler"),
            rebuild_estimator(LogisticRegression, state["logistic"], "logistic"),
        )


class _SortedColumns(_Sklearn):
    """scikit-learn's columns as they come: its classes_ are sorted, ctx.classes are not."""

    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        return self.model_.predict_proba(self._colour(episodes, ctx))


class _Reversed(_Sklearn):
    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        return super()._predict_proba(episodes, ctx)[:, ::-1]


class _IgnoresInput(_Pixels):
    """Reads no stream and declares none: the class frequencies of the training set for every episode."""

    @property
    def modalities(self) -> tuple[str, ...]:
        return ()

    def _fit(self, train, ctx) -> None:
        self.prior_ = np.array([sum(e.label == c for e in train) for c in ctx.classes]) / len(train)

    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        return np.tile(self.prior_, (len(episodes), 1))


class _Shifted(_Sklearn):
    """Columns for the classes it was trained on, zeros appended: right until a class is missing from training."""

    def _predict_proba(self, episodes, ctx) -> np.ndarray:
        seen = self.model_.predict_proba(self._colour(episodes, ctx))[:, np.argsort(self._order(ctx))]
        return np.hstack([seen, np.zeros((len(episodes), len(ctx.classes) - seen.shape[1]))])

    def _order(self, ctx) -> list[int]:
        return [ctx.classes.index(c) for c in self.model_.classes_]


class _Typo(_Pixels):
    def _fit(self, train, ctx) -> None:
        self.scale_ = self.params.temprature  # the typo of the issue: raises AttributeError


def _clean(episode):
    import dataclasses

    return dataclasses.replace(episode, frames=episode.frames.base)


@pytest.mark.parametrize("sound", [_Pixels, _Sklearn])
def test_a_sound_frame_method_passes(sound, tmp_path):
    check_method(sound, workdir=tmp_path)


@pytest.mark.parametrize(
    ("broken", "message"),
    [
        (_Unnormalised, r"predict_proba rows must sum to 1"),
        (_IgnoresNoise, r"noise transform: predictions are identical"),
        (_Random, r"deterministic: two fits with seed 0 differ"),
        (_SortedColumns, r"column order: accuracy .* must follow ctx.classes \['SAFE', 'LOC'"),
        (_Reversed, r"column order: .*align_proba"),
        (_IgnoresInput, r"beats chance: accuracy 0.14 .* does not learn from its input \(it declares no streams\)"),
        (_Shifted, r"missing class: SAFE had no training episodes; .*LOC in column 0"),
        (
            _Typo,
            r"'test-pixels'\): fit: method 'test-pixels' failed at .*test_check_method.py:\d+ \(in _fit\): "
            r"AttributeError: .*temprature",
        ),
    ],
)
def test_broken_methods_fail_with_a_clear_message(broken, message, tmp_path):
    with pytest.raises(MethodCheckFailed, match=message):
        check_method(broken, workdir=tmp_path)


def test_align_proba_puts_estimator_columns_in_class_order_with_zeros_for_unseen_classes():
    method = _Pixels()
    method.classes_ = list(CLASSES)
    proba = np.array([[0.2, 0.8], [0.6, 0.4]])  # an estimator that saw only FCA and LOC, sorted
    aligned = method.align_proba(proba, np.array(["FCA", "LOC"]))
    assert aligned.shape == (2, len(CLASSES))
    np.testing.assert_array_equal(aligned[:, CLASSES.index("FCA")], proba[:, 0])
    np.testing.assert_array_equal(aligned[:, CLASSES.index("LOC")], proba[:, 1])
    assert aligned[:, [CLASSES.index(c) for c in CLASSES if c not in ("FCA", "LOC")]].sum() == 0
    with pytest.raises(MethodContractError, match=r"classes \['MYSTERY'\] that are not in"):
        method.align_proba(proba, ["FCA", "MYSTERY"])
