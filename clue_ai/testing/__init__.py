"""Tools for method authors: ``check_method``, the suite's ``check_estimator``, and synthetic scenes.

``check_method(MethodClass)`` fits the method on a tiny synthetic dataset
(:mod:`clue_ai.testing.scenes`: seven classes with physical-looking cues in frames, audio and
gripper signals) and checks the contract every method must keep, through the same run pipeline
the benchmark uses. Each check that fails raises :class:`MethodCheckFailed` naming the method and
the check; an exception from inside the method's own code is one too, with the file and line where
it was raised:

* ``not fitted``: ``predict_proba`` before ``fit`` raises :class:`~clue_ai.errors.NotFittedError`;
* ``probabilities``: ``[n_episodes, n_classes]``, finite, rows summing to 1;
* ``classes``: ``classes_`` is the context's class list after ``fit``;
* ``column order``: column ``k`` is the probability of ``ctx.classes[k]`` — on the scenes it was
  trained on, the method is right where a permutation of its columns (a scikit-learn estimator's
  sorted ``classes_``, say) would have been;
* ``beats chance``: its training accuracy on those separable scenes is at least twice chance,
  whatever streams it declares (a method that ignores its input fails);
* ``missing class``: fitted with a class that has no training episodes (``ctx.classes`` still
  lists it), the other classes keep their columns (the absent one gets zeros, not a shift);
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
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

from clue_ai.data.episode import Episode
from clue_ai.errors import ClueAIError, DataError, NotFittedError
from clue_ai.methods.base import Method, MethodContext, check_probabilities, validate_params
from clue_ai.methods.errors import method_error
from clue_ai.methods.registry import get_method
from clue_ai.preprocess import PixelDropout, PreprocessConfig, with_pixel_dropout
from clue_ai.testing.learning import learning_problem
from clue_ai.testing.scenes import CLASSES, make_scene_dataset

PREPROCESS = PreprocessConfig(sample_hz=1.0, max_frames=6, image_size=64, window_s=12.0)
"""The checks' preprocessing: the scenes' 12 s at 1 Hz, small images (fast on a CPU)."""


class MethodCheckFailed(AssertionError):
    """A method broke the contract; the message names the method, the check and what was seen."""


MISSING = CLASSES[0]
"""The class left out of training by the ``missing class`` check: the first column, so a shift moves every other."""


def check_method(
    method: type[Method] | str,
    params: Mapping[str, Any] | None = None,
    per_class: int = 3,
    workdir: str | Path | None = None,
) -> None:
    """Check ``method`` (a class or registered name) with ``params`` on synthetic scenes; raise on the first failure.

    ``params`` should make the method quick (few epochs, a small backbone) yet able to learn the scenes it is
    trained on; ``workdir`` holds the feature store and the saved model (a temporary folder when None).
    """
    method_cls = get_method(method) if isinstance(method, str) else method
    with tempfile.TemporaryDirectory() as tmp:
        _Checks(method_cls, dict(params or {})).run(Path(workdir or tmp), per_class)


class _Checks:
    """The checks of one method, each run under :meth:`step`, which names it in any failure."""

    def __init__(self, method_cls: type[Method], params: dict[str, Any]):
        self.method_cls, self.params = method_cls, params
        self.label = f"check_method({getattr(method_cls, 'name', method_cls.__name__)!r})"

    def new(self) -> Method:
        return self.method_cls(self.params)

    @contextmanager
    def step(self, check: str) -> Iterator[None]:
        """Any exception inside is a :class:`MethodCheckFailed` naming ``check`` (and where the method raised it)."""
        try:
            yield
        except MethodCheckFailed:
            raise
        except Exception as error:
            raise MethodCheckFailed(f"{self.label}: {check}: {self.describe(error)}") from error

    def describe(self, error: Exception) -> str:
        """The suite's own errors as they are; anything else with its type and where the method raised it."""
        if isinstance(error, ClueAIError):
            return str(error)
        located = method_error(self.method_cls, error)
        return str(located) if located else f"{type(error).__name__}: {error}"

    def fail(self, check: str, detail: str) -> None:
        raise MethodCheckFailed(f"{self.label}: {check}: {detail}")

    def require(self, check: str, ok: bool, detail: str) -> None:
        if not ok:
            self.fail(check, detail)

    def close(self, check: str, expected: np.ndarray, actual: np.ndarray, detail: str) -> None:
        worst = float(np.max(np.abs(expected - actual))) if expected.shape == actual.shape else float("inf")
        self.require(check, worst <= 1e-6, f"{detail} (largest difference {worst:.3g})")

    def run(self, root: Path, per_class: int) -> None:
        from clue_ai.features import open_store
        from clue_ai.pipeline import Pipeline

        store = open_store(cache_dir=root / "features", device="cpu")
        ctx = MethodContext(classes=list(CLASSES), seed=0, device="cpu", features=store, preprocess=PREPROCESS)
        train, test = make_scene_dataset(per_class, seed=0), make_scene_dataset(1, seed=1000)

        with self.step("params"):
            fresh = self.new()
        with self.step("not fitted"):
            self.expect("not fitted", NotFittedError, lambda: fresh.predict_proba(test, ctx))

        with self.step("fit"):
            first = self.new().fit(train, ctx)
        self.require("classes", first.classes_ == list(CLASSES), f"classes_ is {first.classes_}, expected {CLASSES}")
        with self.step("probabilities"):
            proba = self.probabilities(first, test, ctx)
        with self.step("deterministic"):
            second = self.new().fit(train, ctx)
            self.close("deterministic", proba, second.predict_proba(test, ctx), "two fits with seed 0 differ")

        with self.step("column order"):
            self.learned(first, train, ctx, "")
        with self.step("missing class"):
            present = [e for e in train if e.label != MISSING]
            self.learned(self.new().fit(present, ctx), present, ctx, f"{MISSING} had no training episodes; ")

        with self.step("save/load"):
            folder = first.save(root / "model")
            loaded, _ = self.method_cls.load(folder)
            self.close("save/load", proba, loaded.predict_proba(test, ctx), "the loaded model predicts otherwise")
        with self.step("saved as data"):
            self.saved_as_data(folder, proba, test, ctx)

        with self.step("bad input"):
            self.bad_input(train, ctx)

        with self.step("noise transform"):
            noisy = [with_pixel_dropout(e, PixelDropout(0.9, seed=7)) for e in test]
            noisy_proba = self.probabilities(first, noisy, ctx)
            if "frames" in first.modalities:
                self.require(
                    "noise transform",
                    not np.allclose(noisy_proba, proba, atol=1e-6),
                    "predictions are identical with 90 % of the pixels dropped: the method ignores the frames it is "
                    "given",
                )
        with self.step("fit never sees noise"):
            after = first.predict_proba(test, ctx)
            self.close("fit never sees noise", proba, after, "predicting noisy episodes changed the model")
            pipeline = Pipeline(_InMemory(train + test), store, "cpu", PREPROCESS)
            plain = pipeline.evaluate(first, test, seed=0)[0].proba  # first and second: equal fits (deterministic)
            swept = pipeline.evaluate(second, test, seed=0, noise_levels=(0.0, 0.5))[0].proba
            self.close("fit never sees noise", plain, swept, "clean predictions depend on the noise levels run")

        with self.step("search space"):
            self.search_space()

    def probabilities(self, method: Method, episodes: list[Episode], ctx: MethodContext) -> np.ndarray:
        """``predict_proba``, checked even where a method overrides the base class's public verb."""
        proba = method.predict_proba(episodes, ctx)
        check_probabilities(method.name, np.asarray(proba, dtype=np.float64), len(episodes), ctx.classes)
        return proba

    def learned(self, method: Method, episodes: list[Episode], ctx: MethodContext, context: str) -> None:
        proba = self.probabilities(method, episodes, ctx)
        problem = learning_problem(proba, episodes, ctx.classes, method.modalities)
        if problem is not None:
            kind, detail = problem
            self.fail(kind if not context else "missing class", context + detail)

    def expect(self, check: str, error: type[Exception], call: Callable[[], Any]) -> None:
        try:
            call()
        except error:
            return
        except Exception as other:
            self.fail(check, f"raised {type(other).__name__} ({self.describe(other)}), expected {error.__name__}")
        self.fail(check, f"nothing was raised, expected {error.__name__}")

    def saved_as_data(self, folder: Path, proba: np.ndarray, test: list[Episode], ctx: MethodContext) -> None:
        """A saved model is JSON and ``.npz`` arrays only, and reloads with unpickling disabled to the same
        probabilities, bit for bit: loading a model someone shared runs no code."""
        foreign = sorted(p.name for p in folder.rglob("*") if p.is_file() and p.suffix not in (".json", ".npz"))
        self.require("saved as data", not foreign, f"the model folder holds files other than JSON and .npz: {foreign}")

        def refuse(*args, **kwargs):
            raise MethodCheckFailed(f"{self.label}: saved as data: loading the model unpickled something")

        with mock.patch.multiple(pickle, load=refuse, loads=refuse, Unpickler=refuse):
            loaded, _ = self.method_cls.load(folder)
        again = loaded.predict_proba(test, ctx)
        self.require("saved as data", np.array_equal(again, proba), "the reloaded model's probabilities differ")

    def bad_input(self, train: list[Episode], ctx: MethodContext) -> None:
        foreign = [*train[:-1], dataclasses.replace(train[-1], label="MYSTERY")]
        self.expect("bad input", DataError, lambda: self.new().fit(foreign, ctx))
        uses = self.new().modalities
        if uses:
            stripped = dataclasses.replace(train[0], **_without(uses[0]))
            self.expect("bad input", DataError, lambda: self.new().fit([stripped, *train[1:]], ctx))

    def search_space(self) -> None:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
        suggested = self.method_cls.search_space(study.ask())
        try:
            validate_params(self.method_cls, {**self.params, **suggested})
        except Exception as error:
            self.fail("search space", f"suggested {suggested}, which the method refuses: {error}")


class _InMemory:
    """Just enough of a dataset for the pipeline's evaluation of in-memory episodes."""

    def __init__(self, episodes: list[Episode]):
        self.classes = list(CLASSES)
        self.ids = [e.id for e in episodes]


def _without(modality: str) -> dict[str, Any]:
    fields = {
        "frames": ("frames", "frame_times"),
        "audio": ("audio", "sample_rate"),
        "proprio": ("proprio", "proprio_times"),
    }
    return dict.fromkeys(fields[modality])


__all__ = ["PREPROCESS", "MethodCheckFailed", "check_method"]
