"""The one run pipeline: split → fit on clean training episodes → predict on each transformed test set → scores.

Every command that trains or scores goes through here — the benchmark runner, tuning (on its
cross-validation folds), ``clue-ai train`` and ``clue-ai evaluate`` — so they cannot drift apart:

* **Split.** :func:`clue_ai.splits.dataset_split` of the dataset for the run's seed (the same
  split for every method). A *cross-dataset* run trains on every episode of one dataset and
  tests on every episode of another.
* **Fit** on the training episodes as loaded: clean, never transformed. :meth:`Pipeline.run_together`
  runs the seeds of one configuration with their fits made together
  (:meth:`~clue_ai.methods.Method.fit_together`: one stacked computation for a method that can), each
  run then evaluated on its own; every run's result is the one :meth:`Pipeline.run` gives it.
* **Test-time transforms.** For each pixel-dropout level ``p`` the test episodes are handed to
  ``predict_proba`` through :func:`clue_ai.preprocess.with_pixel_dropout` (level 0 = the clean
  episodes themselves), with the fixed :data:`~clue_ai.preprocess.NOISE_SEED`: one corrupted
  recording per (episode, frame, p), the same for every seed and method, so a seed's noisy test
  features are those another seed or method already extracted wherever their test sets overlap.
* **Scores** per level (:func:`clue_ai.metrics.score`) over the test set's classes. A
  :class:`ClassMap` maps the model's classes onto another label set first (a model trained on the
  simulator's seven classes scored as SAFE-vs-anomaly on imported real recordings): each target
  class's probability is the sum of its model classes' probabilities.
* **Binary labels** (``binary_normal``, a detection spec's binary-trained rows): the same split, then
  every training and test episode whose label is not the normal class becomes :data:`FAILURE`
  (:func:`binary_labels`); the method learns, and is scored on, ``[normal, "failure"]``.

Timing: ``fit_seconds`` is the whole ``fit``; ``extract_seconds`` the part the feature store spent
computing features not yet cached (the frozen backbone on frames, MFCCs on audio); ``train_seconds``
the difference (what the paper's time table measures), so it does not depend on which run happened
to be the first to need a feature. Runs fitted together each record the batch's share (its time over
the number of runs): a throughput, not the time one fit alone takes. Each evaluation's ``seconds`` is
``predict_proba`` with extraction excluded.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from clue_ai.data import Dataset, Episode
from clue_ai.errors import ConfigError
from clue_ai.methods.base import Method, MethodContext, no_progress
from clue_ai.metrics import Scores, score
from clue_ai.preprocess import PixelDropout, PreprocessConfig, with_pixel_dropout
from clue_ai.settings import DEFAULT_TEST_SIZE
from clue_ai.splits import dataset_split

log = logging.getLogger("clue_ai.pipeline")

FAILURE = "failure"
"""The one class binary training gives every episode that is not the normal class."""


@dataclass(frozen=True)
class ClassMap:
    """Model class → target class, e.g. ``{"SAFE": "success", "*": "failure"}`` (``*``: every other class)."""

    mapping: Mapping[str, str]

    @classmethod
    def parse(cls, text: str) -> ClassMap:
        """From ``SAFE=success,*=failure``."""
        mapping: dict[str, str] = {}
        for item in filter(None, (part.strip() for part in text.split(","))):
            source, sep, target = (x.strip() for x in item.partition("="))
            if not sep or not source or not target:
                raise ConfigError(f"--class-map {text!r}: expected MODEL_CLASS=TARGET[,...], got {item!r}")
            if source in mapping:
                raise ConfigError(f"--class-map {text!r}: {source!r} is mapped twice")
            mapping[source] = target
        if not mapping:
            raise ConfigError(f"--class-map {text!r}: no mapping given")
        return cls(mapping)

    def check_sources(self, model_classes: Sequence[str]) -> None:
        """Every class the map names is one of the model's: a misspelt one would silently fall to ``*``."""
        strangers = sorted(set(self.mapping) - {"*", *model_classes})
        if strangers:
            raise ConfigError(f"class map sources {strangers} are not classes of the model {list(model_classes)}")

    def target(self, model_class: str) -> str:
        target = self.mapping.get(model_class, self.mapping.get("*"))
        if target is None:
            raise ConfigError(f"class map does not say what the model's class {model_class!r} becomes (add *=TARGET)")
        return target

    def apply(self, proba: np.ndarray, model_classes: Sequence[str], targets: Sequence[str]) -> np.ndarray:
        """Probabilities over ``targets``: each the sum of the model classes that map to it (every target one of
        ``targets``: :func:`check_classes`, before the episodes are read)."""
        out = np.zeros((len(proba), len(targets)))
        for k, model_class in enumerate(model_classes):
            out[:, list(targets).index(self.target(model_class))] += proba[:, k]
        return out


def binary_labels(episodes: Sequence[Episode], normal: str) -> list[Episode]:
    """``episodes`` labelled ``normal`` or :data:`FAILURE` (every other label); the data themselves are shared."""
    return [e if e.label == normal else replace(e, label=FAILURE) for e in episodes]


def binary_training_class(normal: str, train_classes: Sequence[str], class_map: ClassMap | None) -> str:
    """The training data's normal class for binary training: ``normal`` itself, or, when a class map scores the
    model on another label set, the one training class that maps to ``normal``."""
    if class_map is None:
        found = [normal] if normal in train_classes else []
    else:
        found = [c for c in train_classes if class_map.target(c) == normal]
    if len(found) != 1:
        raise ConfigError(
            f"binary training needs one training class that means {normal!r}; "
            f"the training classes {list(train_classes)} give {found}"
        )
    return found[0]


def check_classes(model_classes: Sequence[str], classes: Sequence[str], class_map: ClassMap | None) -> None:
    """A model scores on other classes than its own only through a class map, which maps every one of the model's
    classes (by name or ``*``) to a class of the test data's: checked before any episode is read."""
    if class_map is None:
        if set(classes) != set(model_classes):
            raise ConfigError(
                f"the model's classes {list(model_classes)} differ from the test data's {list(classes)}: "
                "give a class map (MODEL_CLASS=TARGET,...,*=TARGET)"
            )
        return
    unknown = sorted({class_map.target(c) for c in model_classes} - set(classes))
    if unknown:
        raise ConfigError(f"class map targets {unknown} are not classes of the test data {list(classes)}")


@dataclass
class Evaluation:
    """The test set under one transform: per-episode probabilities and their scores."""

    noise_p: float
    ids: list[str]
    truth: list[str]
    classes: list[str]  # the scoring classes (the model's, or the class map's targets)
    proba: np.ndarray  # [n, len(classes)]
    scores: Scores
    seconds: float  # predict_proba, extraction excluded
    extract_seconds: float

    @property
    def predicted(self) -> list[str]:
        return [self.classes[int(i)] for i in np.argmax(self.proba, axis=1)]


@dataclass
class FitTiming:
    """How long a fit took, and how much of it the feature store spent extracting (see the module docstring)."""

    fit_seconds: float
    extract_seconds: float

    @property
    def train_seconds(self) -> float:
        return self.fit_seconds - self.extract_seconds


@dataclass
class RunResult:
    """What one run produced: the fitted method, its split, timings and one evaluation per noise level."""

    method: Method
    train_ids: list[str]
    test_ids: list[str]
    fit: FitTiming
    evaluations: list[Evaluation] = field(default_factory=list)


class Pipeline:
    """Runs methods on one dataset (and optionally tests on another) with one feature store and device."""

    def __init__(
        self,
        dataset: Dataset,
        features: Any,
        device: str,
        preprocess: PreprocessConfig | None = None,
        logger: logging.Logger = log,
        progress: Callable[..., Any] = no_progress,
    ):
        self.dataset = dataset
        self.features = features
        self.device = device
        self.preprocess = preprocess or PreprocessConfig()
        self.logger = logger
        self.progress = progress

    def split(self, seed: int, test_size: float = DEFAULT_TEST_SIZE) -> tuple[list[str], list[str]]:
        """The seed's stratified (train ids, test ids)."""
        split = dataset_split(self.dataset, seed, test_size)
        return list(split.train), list(split.test)

    def load(self, ids: Sequence[str], dataset: Dataset | None = None) -> list[Episode]:
        dataset = dataset or self.dataset
        with self.progress("loading episodes", len(ids)) as advance:
            episodes = []
            for episode_id in ids:
                episodes.append(dataset.load(episode_id))
                advance()
        return episodes

    def context(
        self,
        seed: int,
        report: Callable[[int, float], None] | None = None,
        validation=None,
        classes: Sequence[str] | None = None,
    ) -> MethodContext:
        """What a method is handed; its ``classes`` the dataset's unless given (binary training's)."""
        return MethodContext(
            classes=list(classes if classes is not None else self.dataset.classes),
            seed=seed,
            device=self.device,
            features=self.features,
            preprocess=self.preprocess,
            logger=self.logger,
            progress=self.progress,
            report=report,
            validation=validation,
        )

    def fit(
        self,
        method: Method,
        train: Sequence[Episode],
        seed: int,
        validation: Sequence[Episode] | None = None,
        report: Callable[[int, float], None] | None = None,
        classes: Sequence[str] | None = None,
    ) -> FitTiming:
        """Fit ``method`` on the clean ``train`` episodes (on ``classes``: default the dataset's)."""
        return self._timed(lambda: method.fit(train, self.context(seed, report, validation, classes)))

    def _timed(self, fit: Callable[[], Any], runs: int = 1) -> FitTiming:
        """``fit()``'s wall time and the feature store's extraction time in it, each run's share of ``runs``."""
        before = self._extracted()
        start = time.perf_counter()
        fit()
        return FitTiming((time.perf_counter() - start) / runs, (self._extracted() - before) / runs)

    def evaluate(
        self,
        method: Method,
        test: Sequence[Episode],
        seed: int,
        noise_levels: Sequence[float] = (0.0,),
        class_map: ClassMap | None = None,
        classes: Sequence[str] | None = None,
    ) -> list[Evaluation]:
        """Predict ``test`` under each pixel-dropout level and score it (over ``classes``: default the model's)."""
        classes = list(classes) if classes is not None else list(method.classes_ or [])
        check_classes(method.classes_ or [], classes, class_map)
        truth = [episode.label for episode in test]
        unknown = sorted(set(truth) - set(classes))
        if unknown:
            raise ConfigError(f"test labels {unknown} are not among the scoring classes {classes}")
        ctx = self.context(seed)
        out = []
        for p in noise_levels:
            episodes = [with_pixel_dropout(e, PixelDropout(p)) for e in test]
            before = self._extracted()
            start = time.perf_counter()
            proba = method.predict_proba(episodes, ctx)
            seconds = time.perf_counter() - start
            extract = self._extracted() - before
            if class_map is not None:
                proba = class_map.apply(proba, method.classes_, classes)
            elif classes != method.classes_:
                proba = proba[:, [method.classes_.index(c) for c in classes]]
            predicted = [classes[int(i)] for i in np.argmax(proba, axis=1)]
            evaluation = Evaluation(
                float(p),
                [e.id for e in test],
                truth,
                classes,
                proba,
                score(truth, predicted, classes),
                seconds - extract,
                extract,
            )
            out.append(evaluation)
        return out

    def run(
        self,
        method: Method,
        seed: int,
        test_size: float = DEFAULT_TEST_SIZE,
        noise_levels: Sequence[float] = (0.0,),
        test_dataset: Dataset | None = None,
        class_map: ClassMap | None = None,
        binary_normal: str | None = None,
    ) -> RunResult:
        """Split (or take every episode of both datasets) → fit → evaluate at each noise level.

        ``binary_normal``: train and score on that class (of the scoring classes) against :data:`FAILURE`.
        """
        (result,) = self.run_together([method], [seed], test_size, noise_levels, test_dataset, class_map, binary_normal)
        return result

    def run_together(
        self,
        methods: Sequence[Method],
        seeds: Sequence[int],
        test_size: float = DEFAULT_TEST_SIZE,
        noise_levels: Sequence[float] = (0.0,),
        test_dataset: Dataset | None = None,
        class_map: ClassMap | None = None,
        binary_normal: str | None = None,
    ) -> list[RunResult]:
        """:meth:`run` of each method (one configuration) on its seed, their fits made together
        (:meth:`~clue_ai.methods.Method.fit_together`). Each run's fit timing is the batch's share: the
        batch's time divided by the number of methods."""
        if test_dataset is None:
            splits = [self.split(seed, test_size) for seed in seeds]
            source = self.dataset
        else:
            splits = [(list(self.dataset.ids), list(test_dataset.ids))] * len(seeds)
            source = test_dataset
        train_lists, test_lists = [train for train, _ in splits], [test for _, test in splits]
        if source is self.dataset:  # one seed's test episodes are another's training episodes: read them once
            loaded = self._load_each([*train_lists, *test_lists], source)
            trains, tests = loaded[: len(seeds)], loaded[len(seeds) :]
        else:
            trains, tests = self._load_each(train_lists, self.dataset), self._load_each(test_lists, source)
        train_classes, test_classes = None, list(source.classes)
        if binary_normal is not None:
            train_normal = binary_training_class(binary_normal, self.dataset.classes, class_map)
            trains, train_classes = [binary_labels(t, train_normal) for t in trains], [train_normal, FAILURE]
            test_classes = [binary_normal, FAILURE]
        contexts = [self.context(seed, classes=train_classes) for seed in seeds]
        fit = self._timed(lambda: type(methods[0]).fit_together(methods, trains, contexts), len(methods))
        results = []
        for method, seed, (train_ids, test_ids), test in zip(methods, seeds, splits, tests, strict=True):
            if binary_normal is not None:
                test = binary_labels(test, binary_normal)
            evaluations = self.evaluate(method, test, seed, noise_levels, class_map, test_classes)
            results.append(RunResult(method, train_ids, test_ids, fit, evaluations))
        return results

    def _load_each(self, id_lists: Sequence[Sequence[str]], dataset: Dataset) -> list[list[Episode]]:
        """The episodes of each list, every episode read once however many lists name it (seeds' splits overlap)."""
        unique = list(dict.fromkeys(i for ids in id_lists for i in ids))
        loaded = dict(zip(unique, self.load(unique, dataset), strict=True))
        return [[loaded[i] for i in ids] for ids in id_lists]

    def _extracted(self) -> float:
        stats = getattr(self.features, "stats", None)
        return stats.extract_seconds if stats is not None else 0.0
