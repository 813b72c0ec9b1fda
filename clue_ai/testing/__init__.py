"""Tools for method authors: ``check_method``, the suite's ``check_estimator``, and synthetic scenes.

``check_method(MethodClass)`` fits the method on a tiny synthetic dataset
(:mod:`clue_ai.testing.scenes`: seven classes with physical-looking cues in frames, audio and
gripper signals) and checks the contract every method must keep, through the same run pipeline
the benchmark uses. Each check that fails raises :class:`MethodCheckFailed` naming the check:

* ``not fitted``: ``predict_proba`` before ``fit`` raises :class:`~clue_ai.errors.NotFittedError`;
* ``probabilities``: ``[n_episodes, n_classes]`` in the order of ``classes_``, rows summing to 1;
* ``classes``: ``classes_`` is the context's class list after ``fit``;
* ``bad input``: a training label outside the classes, or an episode without a stream the method
  uses, is a :class:`~clue_ai.errors.DataError`;
* ``deterministic``: the same seed and data give the same probabilities;
* ``save/load``: a saved and loaded model predicts the same probabilities;
* ``saved as data``: the saved folder holds only JSON and ``.npz`` files and reloads, with unpickling
  disabled, to identical probabilities;
* ``noise transform``: when the method reads frames, its predictions change under strong pixel
  dropout (the pipeline's test-time transform) — a method that ignores it cannot be compared;
* ``fit never sees noise``: predicting noisy episodes leaves the fitted model unchanged, and a
  run with test noise levels gives the same clean predictions as one without;
* ``search space``: ``search_space`` suggests parameters the method accepts.
"""

from __future__ import annotations

import dataclasses
import pickle
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

from clue_ai.data.episode import Episode
from clue_ai.errors import DataError, MethodContractError, NotFittedError
from clue_ai.methods.base import Method, MethodContext, validate_params
from clue_ai.methods.registry import get_method
from clue_ai.preprocess import PixelDropout, PreprocessConfig, with_pixel_dropout
from clue_ai.testing.scenes import CLASSES, make_scene_dataset

PREPROCESS = PreprocessConfig(sample_hz=1.0, max_frames=6, image_size=64, window_s=12.0)
"""The checks' preprocessing: the scenes' 12 s at 1 Hz, small images (fast on a CPU)."""


class MethodCheckFailed(AssertionError):
    """A method broke the contract; the message names the check and what was seen."""


def check_method(
    method: type[Method] | str,
    params: Mapping[str, Any] | None = None,
    per_class: int = 3,
    workdir: str | Path | None = None,
) -> None:
    """Check ``method`` (a class or registered name) with ``params`` on synthetic scenes; raise on the first failure.

    ``params`` should make the method quick (few epochs, a small backbone); ``workdir`` holds the
    feature store and the saved model (a temporary folder when None).
    """
    method_cls = get_method(method) if isinstance(method, str) else method
    label = f"check_method({method_cls.__name__})"
    try:
        _run_checks(method_cls, dict(params or {}), per_class, workdir, label)
    except MethodContractError as error:
        raise MethodCheckFailed(f"{label}: probabilities: {error}") from error


def _run_checks(method_cls: type[Method], params: dict, per_class: int, workdir, label: str) -> None:
    from clue_ai.features import FeatureStore
    from clue_ai.pipeline import Pipeline

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(workdir or tmp)
        store = FeatureStore(root / "features", device="cpu")
        ctx = MethodContext(classes=list(CLASSES), seed=0, device="cpu", features=store, preprocess=PREPROCESS)
        train, test = make_scene_dataset(per_class, seed=0), make_scene_dataset(1, seed=1000)

        fresh = method_cls(params)
        _expect(label, "not fitted", NotFittedError, lambda: fresh.predict_proba(test, ctx))

        first = method_cls(params).fit(train, ctx)
        _check(label, "classes", first.classes_ == list(CLASSES), f"classes_ is {first.classes_}, expected {CLASSES}")
        proba = first.predict_proba(test, ctx)
        _check_probabilities(label, proba, len(test))

        second = method_cls(params).fit(train, ctx)
        _check_close(label, "deterministic", proba, second.predict_proba(test, ctx), "two fits with seed 0 differ")

        folder = first.save(root / "model")
        loaded, _ = method_cls.load(folder)
        _check_close(label, "save/load", proba, loaded.predict_proba(test, ctx), "the loaded model predicts otherwise")
        _check_saved_as_data(label, method_cls, folder, proba, test, ctx)

        _check_bad_input(label, method_cls, params, train, ctx)

        noisy = [with_pixel_dropout(e, PixelDropout(0.9, seed=7)) for e in test]
        noisy_proba = first.predict_proba(noisy, ctx)
        _check_probabilities(label, noisy_proba, len(test))
        if "frames" in first.modalities:
            _check(
                label,
                "noise transform",
                not np.allclose(noisy_proba, proba, atol=1e-6),
                "predictions are identical with 90 % of the pixels dropped: the method ignores the frames it is given",
            )
        after = first.predict_proba(test, ctx)
        _check_close(label, "fit never sees noise", proba, after, "predicting noisy episodes changed the model")
        pipeline = Pipeline(_InMemory(train + test), store, "cpu", PREPROCESS)
        plain = pipeline.evaluate(method_cls(params).fit(train, ctx), test, seed=0)[0].proba
        swept = pipeline.evaluate(method_cls(params).fit(train, ctx), test, seed=0, noise_levels=(0.0, 0.5))[0].proba
        _check_close(label, "fit never sees noise", plain, swept, "clean predictions depend on the noise levels run")

        _check_search_space(label, method_cls, params)


class _InMemory:
    """Just enough of a dataset for the pipeline's evaluation of in-memory episodes."""

    def __init__(self, episodes: list[Episode]):
        self.classes = list(CLASSES)
        self.ids = [e.id for e in episodes]


def _check(label: str, check: str, ok: bool, detail: str) -> None:
    if not ok:
        raise MethodCheckFailed(f"{label}: {check}: {detail}")


def _check_close(label: str, check: str, expected: np.ndarray, actual: np.ndarray, detail: str) -> None:
    worst = float(np.max(np.abs(expected - actual))) if expected.shape == actual.shape else float("inf")
    _check(label, check, worst <= 1e-6, f"{detail} (largest difference {worst:.3g})")


def _check_probabilities(label: str, proba: np.ndarray, n: int) -> None:
    _check(
        label, "probabilities", proba.shape == (n, len(CLASSES)), f"shape {proba.shape}, expected {(n, len(CLASSES))}"
    )
    _check(label, "probabilities", bool(np.allclose(proba.sum(axis=1), 1.0)), "rows do not sum to 1")


def _expect(label: str, check: str, error: type[Exception], call) -> None:
    try:
        call()
    except error:
        return
    except Exception as other:
        message = f"{label}: {check}: raised {type(other).__name__} ({other}), expected {error.__name__}"
        raise MethodCheckFailed(message) from other
    raise MethodCheckFailed(f"{label}: {check}: nothing was raised, expected {error.__name__}")


def _check_saved_as_data(label: str, method_cls: type[Method], folder: Path, proba: np.ndarray, test, ctx) -> None:
    """A saved model is JSON and ``.npz`` arrays only, and reloads with unpickling disabled to the same
    probabilities, bit for bit: loading a model someone shared runs no code."""
    foreign = sorted(p.name for p in folder.rglob("*") if p.is_file() and p.suffix not in (".json", ".npz"))
    _check(label, "saved as data", not foreign, f"the model folder holds files other than JSON and .npz: {foreign}")

    def refuse(*args, **kwargs):
        raise MethodCheckFailed(f"{label}: saved as data: loading the model unpickled something")

    with mock.patch.multiple(pickle, load=refuse, loads=refuse, Unpickler=refuse):
        loaded, _ = method_cls.load(folder)
    again = loaded.predict_proba(test, ctx)
    _check(label, "saved as data", np.array_equal(again, proba), "the reloaded model's probabilities differ")


def _check_bad_input(label: str, method_cls: type[Method], params: dict, train: list[Episode], ctx) -> None:
    foreign = [*train[:-1], dataclasses.replace(train[-1], label="MYSTERY")]
    _expect(label, "bad input", DataError, lambda: method_cls(params).fit(foreign, ctx))
    uses = method_cls(params).modalities
    if uses:
        stripped = dataclasses.replace(train[0], **_without(uses[0]))
        _expect(label, "bad input", DataError, lambda: method_cls(params).fit([stripped, *train[1:]], ctx))


def _without(modality: str) -> dict[str, Any]:
    fields = {
        "frames": ("frames", "frame_times"),
        "audio": ("audio", "sample_rate"),
        "proprio": ("proprio", "proprio_times"),
    }
    return dict.fromkeys(fields[modality])


def _check_search_space(label: str, method_cls: type[Method], params: dict) -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    suggested = method_cls.search_space(study.ask())
    try:
        validate_params(method_cls, {**params, **suggested})
    except Exception as error:
        message = f"{label}: search space: suggested {suggested}, which the method refuses: {error}"
        raise MethodCheckFailed(message) from error


__all__ = ["PREPROCESS", "MethodCheckFailed", "check_method"]
