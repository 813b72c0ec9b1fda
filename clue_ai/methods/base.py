"""The estimator shape every identification method has, and what a method may use (its context).

A method is small and uniform, like a scikit-learn estimator: validated ``Params`` whose defaults
are the paper's, ``fit`` on training episodes, ``predict_proba`` giving ``[n_episodes, n_classes]``
in the order of ``classes_``. The base class is a *template*: its public verbs validate the
episodes, set ``classes_``, raise one :class:`~clue_ai.errors.NotFittedError`, check the output
and call the subclass's ``_fit`` / ``_predict_proba`` (and optionally ``_explain``). So a new
method needs only its ``Params`` and those two private methods; ``save``/``load`` work for every
method (a JSON description beside the fitted state as arrays and JSON, :mod:`clue_ai.methods.state`;
a method holding objects gives a ``_state``/``_from_state`` pair).

Column ``k`` is ``classes_[k]`` (= ``ctx.classes``), and a class without training episodes keeps its
column, of zeros. No shape check can see a column order, so :meth:`Method.align_proba` does the
reordering a scikit-learn estimator's own (sorted, seen-only) ``classes_`` need, and
``check_method`` tests it.

One error type per violation, everywhere: bad parameters are a ``ConfigError``; episodes without
a stream the method uses, with a label outside the classes, or training episodes carrying
test-time noise are a ``DataError`` naming the episode; predicting before fitting is a
``NotFittedError``; probabilities of the wrong shape, negative or not summing to 1 are a
``MethodContractError``. ``predict_proba`` and ``explain`` hand the subclass a context with the
fitted ``classes_`` and the preprocessing ``fit`` used, whatever the caller's context says, so a
saved model predicts on any dataset exactly as it was trained. Methods never read dataset files
and never apply test-time noise: the run pipeline (:mod:`clue_ai.pipeline`) hands
``predict_proba`` episodes whose frames already carry it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, get_args

import numpy as np
from pydantic import BaseModel, ValidationError

from clue_ai import __version__
from clue_ai.atomic import swap_into_place
from clue_ai.data.episode import Episode
from clue_ai.errors import ConfigError, DataError, MethodContractError, NotFittedError, Problem
from clue_ai.methods.state import read_state, write_json, write_state
from clue_ai.owned import UnsafePath, is_marked, mark, refuse_link
from clue_ai.preprocess import PreprocessConfig, frames_transform

Advance = Callable[..., None]
MODEL_FORMAT = 3
LEGACY_FORMATS = (1, 2)  # the fitted object was a pickle: refused, never read
DESCRIPTION_FILE = "method.json"
LEGACY_STATE_FILE = "state.pkl"
SAVING_SUFFIX = ".saving"  # ``.<folder>.saving``: where a model is written before it takes the folder's place
SAVING_MARKER = ".clue-ai-saving"


def check_model_folder(folder: Path) -> None:
    """Refuse a folder a model may not be saved into: a link, or one that holds files but no ``method.json`` (a
    dataset, a report): a model goes into a new or empty folder, or replaces the model in a model folder."""
    refuse_link(folder, "model folder")
    if folder.is_dir() and any(folder.iterdir()) and not (folder / DESCRIPTION_FILE).is_file():
        raise ConfigError(
            f"{folder} holds files but no {DESCRIPTION_FILE}: it is not a model folder, and a model is saved only "
            "into a new or empty folder or over another model"
        )


_BASE_ATTRIBUTES = frozenset({"params", "classes_", "preprocess_"})
PROBABILITY_TOLERANCE = 1e-5


@contextmanager
def no_progress(description: str, total: int | None = None) -> Iterator[Advance]:
    """The default progress reporter: does nothing."""
    yield lambda n=1: None


@dataclass(frozen=True)
class Explanation:
    """Why a method decided as it did for one episode: its weighting of the sampled frames and a
    class activation map of one frame (the image it saw, a heatmap in [0, 1])."""

    episode: str
    target: str  # the class explained
    probabilities: dict[str, float]
    frame_indices: list[int]  # indices into the episode's frames of the frames the method saw
    frame_times: list[float]
    frame_weights: list[float] | None  # e.g. attention per sampled frame; None when the method has none
    frame_index: int  # the frame of the activation map
    image: np.ndarray  # uint8 [S, S, 3], that frame as the method saw it
    heatmap: np.ndarray  # float32 [S, S] in [0, 1]

    def overlay(self, alpha: float = 0.5) -> np.ndarray:
        """The heatmap (jet colour map) blended over the image, uint8 RGB."""
        import cv2

        colours = cv2.applyColorMap(np.uint8(255 * np.clip(self.heatmap, 0, 1)), cv2.COLORMAP_JET)
        colours = cv2.cvtColor(colours, cv2.COLOR_BGR2RGB).astype(np.float32)
        return np.uint8(np.clip((1 - alpha) * self.image.astype(np.float32) + alpha * colours, 0, 255))


@dataclass(frozen=True)
class MethodContext:
    """What a method may use besides its episodes: facts about the data and services, not run settings.

    ``classes`` is the label set (the columns of ``predict_proba``; at predict time the base class
    passes the fitted ``classes_``). ``features`` is the feature store. ``report(step, value)`` is how
    a method publishes an intermediate validation score (one per epoch) so a tuner can prune it; it
    may raise the tuner's prune exception, which the method must let through. ``validation`` holds
    episodes an iterative method may score itself on after each epoch for that report (a tuner's
    cross-validation fold); it must never train on them.
    """

    classes: Sequence[str]
    seed: int = 0
    device: str = "cpu"
    features: Any = None  # clue_ai.features.FeatureStore: cached backbone outputs
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    logger: logging.Logger = field(default_factory=lambda: logging.getLogger("clue_ai.method"))
    progress: Callable[[str, int | None], AbstractContextManager[Advance]] = no_progress
    report: Callable[[int, float], None] | None = None
    validation: Sequence[Episode] | None = None


class Method(ABC):
    """Base class of identification methods; subclasses set ``name``, ``Params``, ``_fit`` and ``_predict_proba``."""

    name: ClassVar[str]
    Params: ClassVar[type[BaseModel]]

    def __init__(self, params: BaseModel | Mapping[str, Any] | None = None, **overrides: Any):
        self.params = validate_params(type(self), params, overrides)
        self.classes_: list[str] | None = None
        self.preprocess_: PreprocessConfig | None = None  # the preprocessing fit used; predict uses it too

    @property
    def modalities(self) -> tuple[str, ...]:
        """The streams this configured method reads (checked on every episode it is handed)."""
        return tuple(getattr(self.params, "modalities", ()))

    # -- the template ---------------------------------------------------------------------------

    def fit(self, train: Sequence[Episode], ctx: MethodContext) -> Method:
        """Learn from the (clean) training episodes; ``classes_`` becomes ``ctx.classes``."""
        train, ctx = self._begin_fit(train, ctx)
        try:
            self._fit(train, ctx)
        except BaseException:
            self.classes_ = None  # a failed fit leaves no model that claims to be fitted
            raise
        return self

    @classmethod
    def fit_together(
        cls, methods: Sequence[Method], trains: Sequence[Sequence[Episode]], contexts: Sequence[MethodContext]
    ) -> None:
        """Fit each of ``methods`` (instances of this class) on its own training set and context, as
        ``method.fit(train, ctx)`` would: the seeds of one configuration, say. A method that can train
        several models as one computation overrides :meth:`_fit_together`; the default fits them one by one.
        If any fit fails, none of ``methods`` claims to be fitted."""
        if not all(type(m) is cls for m in methods) or not len(methods) == len(trains) == len(contexts):
            raise ConfigError(f"{cls.name}: fit_together takes one {cls.__name__}, training set and context each")
        begun = [m._begin_fit(t, c) for m, t, c in zip(methods, trains, contexts, strict=True)]
        try:
            if len(methods) == 1:  # one fit is a plain fit: the reference every fit together is held to
                methods[0]._fit(*begun[0])
            else:
                cls._fit_together(list(methods), [t for t, _ in begun], [c for _, c in begun])
        except BaseException:
            for method in methods:
                method.classes_ = None
            raise

    def _begin_fit(self, train: Sequence[Episode], ctx: MethodContext) -> tuple[list[Episode], MethodContext]:
        """Check the training episodes and classes and set ``classes_``: what every fit does first."""
        train = list(train)
        if not train:
            raise DataError(Problem(f"{self.name}: no training episodes"))
        classes = list(ctx.classes)
        if len(set(classes)) != len(classes) or not classes:
            raise ConfigError(f"{self.name}: the classes must be distinct and non-empty, got {classes}")
        self._check(train, labels=classes, clean=True)
        if ctx.validation:
            self._check(ctx.validation, labels=classes, clean=True)
        self.classes_, self.preprocess_ = classes, ctx.preprocess
        return train, dataclasses.replace(ctx, classes=classes)

    def predict_proba(self, episodes: Sequence[Episode], ctx: MethodContext) -> np.ndarray:
        """Class probabilities ``[len(episodes), len(classes_)]``, rows summing to 1 (checked)."""
        classes = self._fitted_classes("predict")
        episodes = list(episodes)
        self._check(episodes)
        if not episodes:
            return np.zeros((0, len(classes)))
        proba = np.asarray(self._predict_proba(episodes, self._fitted_context(ctx)), dtype=np.float64)
        check_probabilities(self.name, proba, len(episodes), classes)
        return proba

    def predict(self, episodes: Sequence[Episode], ctx: MethodContext) -> list[str]:
        """The most probable class of each episode."""
        proba = self.predict_proba(episodes, ctx)
        return [self.classes_[i] for i in np.argmax(proba, axis=1)]

    @classmethod
    def trains_together(cls) -> bool:
        """Whether :meth:`fit_together` fits several models as one computation (the method overrides
        ``_fit_together``): only then is it worth a benchmark's grouping seeds."""
        return cls._fit_together.__func__ is not Method._fit_together.__func__

    def can_explain(self) -> bool:
        """Whether this configured method gives an :class:`Explanation` (its class overrides ``_explain``; a
        subclass whose configurations differ, CLUE-AI without its visual stream, says so here too)."""
        return type(self)._explain is not Method._explain

    def explain(
        self, episode: Episode, ctx: MethodContext, frame: int | None = None, target: str | None = None
    ) -> Explanation:
        """Frame weights and a class activation map for ``episode`` (``frame``: an index into its frames)."""
        classes = self._fitted_classes("explain")
        if not self.can_explain():
            raise ConfigError(
                f"method {self.name!r}, as configured, cannot explain its decisions (no frames weighed, no class "
                "activation map)"
            )
        if target is not None and target not in classes:
            raise ConfigError(f"unknown class {target!r}; the model's classes are {classes}")
        self._check([episode])
        return self._explain(episode, self._fitted_context(ctx), frame, target)

    # -- what a subclass writes -----------------------------------------------------------------

    @abstractmethod
    def _fit(self, train: list[Episode], ctx: MethodContext) -> None:
        """Learn from checked training episodes; ``self.classes_`` is already ``ctx.classes``."""

    @abstractmethod
    def _predict_proba(self, episodes: list[Episode], ctx: MethodContext) -> np.ndarray:
        """Probabilities ``[len(episodes), len(ctx.classes)]`` for checked, non-empty ``episodes``."""

    def _explain(self, episode: Episode, ctx: MethodContext, frame: int | None, target: str | None) -> Explanation:
        raise NotImplementedError

    @classmethod
    def _fit_together(cls, methods: list[Method], trains: list[list[Episode]], contexts: list[MethodContext]) -> None:
        """``_fit`` of every method on its checked episodes (``classes_`` set); override to fit them as one."""
        for method, train, ctx in zip(methods, trains, contexts, strict=True):
            method._fit(train, ctx)

    def align_proba(self, proba: np.ndarray, estimator_classes: Sequence[Any]) -> np.ndarray:
        """``proba``, whose columns follow ``estimator_classes``, with its columns in the order of ``classes_``.

        The rule of ``_predict_proba``: column ``k`` is ``ctx.classes[k]``. A scikit-learn estimator's
        ``predict_proba`` follows its own ``classes_`` instead (sorted, and only the labels it was fitted on),
        so return ``self.align_proba(estimator.predict_proba(X), estimator.classes_)``: every column moves to
        its class, and a class absent from the training episodes gets a column of zeros.
        """
        classes = self._fitted_classes("align probabilities")
        proba, names = np.asarray(proba, dtype=np.float64), [str(c) for c in estimator_classes]
        if proba.ndim != 2 or proba.shape[1] != len(names):
            raise MethodContractError(f"{self.name}: align_proba got shape {proba.shape} for the classes {names}")
        unknown = sorted(set(names) - set(classes))
        if unknown:
            raise MethodContractError(f"{self.name}: align_proba got classes {unknown} that are not in {classes}")
        aligned = np.zeros((len(proba), len(classes)))
        aligned[:, [classes.index(name) for name in names]] = proba
        return aligned

    @property
    def provenance(self) -> dict[str, Any]:
        """Where the fitted model's pretrained parts came from (e.g. backbone weights); recorded with every result."""
        return {}

    def resolved_weights(self, features: Any) -> dict[str, Any]:
        """The identity of the pretrained weights this configured method would use (before fitting): part of a
        run's identity, so that new checkpoints are never mistaken for the ones a recorded run used."""
        return {}

    # -- what a benchmark asks of a method (so that the benchmark layer knows no method's parameters) -----

    natural_reference: ClassVar[bool] = False
    """Whether a spec's variant of this method without overrides is, by default, the row the others are
    compared with (the framework's own model is; a spec's ``reference:`` key decides over it)."""

    @property
    def epochs(self) -> int | None:
        """The training passes this configured method makes (a run records its time per epoch); None: no epochs."""
        return None

    def falls_back_to_random_weights(self, weights: Mapping[str, Any]) -> bool:
        """Whether ``weights`` (this method's :meth:`resolved_weights`) are random where pretrained ones were
        wanted. A method whose parameters can ask for random weights on purpose overrides it to say so."""
        return weights.get("weights") == "random"

    @classmethod
    def search_space(cls, trial: Any) -> dict[str, Any]:
        """Parameter overrides suggested by an Optuna ``trial``; the default tunes nothing."""
        return {}

    # -- persistence ----------------------------------------------------------------------------

    def _state(self) -> dict[str, Any]:
        """The fitted state as data (arrays, numbers, strings, lists and mappings of them), saved as
        ``state.npz`` + ``state.json``. The default takes every attribute the subclass set; override it
        (with :meth:`_from_state`) when those hold objects such as networks or estimators."""
        return {k: v for k, v in vars(self).items() if k not in _BASE_ATTRIBUTES}

    def _from_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`_state` gave; ``params``, ``classes_`` and ``preprocess_`` are already set."""
        for key, value in state.items():
            setattr(self, key, value)

    def save(self, folder: str | Path, extra: Mapping[str, Any] | None = None) -> Path:
        """Write ``method.json`` (what the model is) and the fitted state as data (``state.npz`` of arrays,
        ``state.json``) to ``folder``: a model folder holds no code, so loading one runs none.

        The model is written whole beside ``folder`` and then takes its place (:mod:`clue_ai.atomic`): a save
        cut short leaves the previous model as it was, never one model's weights under another's description.
        """
        self._fitted_classes("save")
        folder = Path(folder)
        check_model_folder(folder)
        stage = folder.parent / f".{folder.name}{SAVING_SUFFIX}"
        refuse_link(stage, "model staging folder")
        if stage.is_dir():
            if not is_marked(stage, SAVING_MARKER):
                raise UnsafePath(
                    f"{stage} exists but was not made by a clue-ai save; nothing was written: move it away and rerun"
                )
            shutil.rmtree(stage)  # an interrupted save's
        stage.mkdir(parents=True)
        mark(stage, SAVING_MARKER)
        description = {
            "format": MODEL_FORMAT,
            "method": self.name,
            "clue_ai": __version__,
            "params": self.params.model_dump(mode="json"),
            "classes": self.classes_,
            "preprocess": self.preprocess_.model_dump(mode="json"),
            "provenance": self.provenance,
            **dict(extra or {}),
        }
        write_state(stage, self._state())
        write_json(stage / DESCRIPTION_FILE, description)
        swap_into_place(stage, folder, SAVING_MARKER)  # the previous model goes (an older save's state.pkl with it)
        (folder / SAVING_MARKER).unlink()  # kept until here: a stage left by a kill is always recognisably a save's
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> tuple[Method, dict[str, Any]]:
        """A fitted method from ``folder`` and its description; ``Method.load`` finds the class by name.

        Only JSON and ``.npz`` arrays (``allow_pickle=False``) are read, so a shared folder runs no code;
        a folder saved by an older clue-ai as a pickle is refused with how to retrain it.
        """
        from clue_ai.methods.registry import get_method

        folder = Path(folder)
        description_path = folder / DESCRIPTION_FILE
        if not description_path.is_file():
            raise ConfigError(f"{folder} is not a saved model folder: {DESCRIPTION_FILE} is missing")
        try:
            description = json.loads(description_path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ConfigError(f"{description_path}: invalid JSON ({error})") from None
        if not isinstance(description, dict):
            raise ConfigError(f"{description_path}: not a model description (expected a JSON object)")
        name = description.get("method")
        if description.get("format") in LEGACY_FORMATS:
            raise ConfigError(
                f"{folder} was saved by an older clue-ai as a pickle ({LEGACY_STATE_FILE}), which is not loaded "
                f"because unpickling can run code; retrain it: clue-ai train DATASET --method {name} --out {folder}"
            )
        if description.get("format") != MODEL_FORMAT:
            raise ConfigError(f"{description_path}: not a format-{MODEL_FORMAT} model description")
        method_cls = get_method(name) if cls is Method else cls
        if method_cls.name != name:
            raise ConfigError(f"{description_path}: the model is a {name!r} model, not {method_cls.name!r}")
        state = read_state(folder)
        try:
            method = method_cls(description["params"])
            method.classes_ = [str(c) for c in description["classes"]]
            method.preprocess_ = PreprocessConfig(**description["preprocess"])
        except (KeyError, TypeError, ValidationError) as error:
            first = str(error).splitlines()[0]
            raise ConfigError(f"{description_path}: not a valid {name!r} model description ({first})") from None
        try:
            method._from_state(state)
        except (KeyError, TypeError, ValueError, IndexError) as error:
            message = f"{folder}: does not hold a fitted {name!r} model ({type(error).__name__}: {error})"
            raise ConfigError(message) from None
        return method, description

    # -- checks ---------------------------------------------------------------------------------

    def _fitted_context(self, ctx: MethodContext) -> MethodContext:
        """``ctx`` with the fitted classes and preprocessing: prediction sees episodes as fit did."""
        return dataclasses.replace(ctx, classes=list(self.classes_), preprocess=self.preprocess_)

    def _fitted_classes(self, verb: str) -> list[str]:
        if self.classes_ is None:
            raise NotFittedError(f"{self.name}: fit or load the model before you {verb}")
        return self.classes_

    def _check(self, episodes: Sequence[Episode], labels: Sequence[str] | None = None, clean: bool = False) -> None:
        """Every problem with ``episodes`` at once: missing streams, labels outside ``labels``, noisy frames."""
        problems: list[Problem] = []
        uses = f"{self.name} uses {list(self.modalities)}"
        for episode in episodes:
            try:
                episode.require(self.modalities)
            except DataError as error:
                problems += [Problem(f"{p.message}; {uses}", p.episode) for p in error.problems]
            if labels is not None and episode.label not in labels:
                problems.append(
                    Problem(f"label {episode.label!r} is not one of the classes {list(labels)}", episode.id)
                )
            if clean and frames_transform(episode) is not None:
                problems.append(
                    Problem("training episodes must be clean, but its frames carry test-time noise", episode.id)
                )
        if problems:
            raise DataError(problems)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


def check_probabilities(method: str, proba: np.ndarray, n_episodes: int, classes: Sequence[str]) -> None:
    """The output contract of ``predict_proba``: ``[n_episodes, len(classes)]``, finite, non-negative, rows
    summing to 1; a :class:`~clue_ai.errors.MethodContractError` naming ``method`` otherwise."""
    if proba.shape != (n_episodes, len(classes)):
        raise MethodContractError(
            f"{method}: predict_proba returned shape {proba.shape}, expected ({n_episodes}, {len(classes)}) "
            f"for {n_episodes} episodes and the classes {list(classes)}"
        )
    if not np.isfinite(proba).all() or (proba < -PROBABILITY_TOLERANCE).any():
        raise MethodContractError(f"{method}: predict_proba returned negative or non-finite probabilities")
    sums = proba.sum(axis=1)
    worst = int(np.argmax(np.abs(sums - 1)))
    if abs(sums[worst] - 1) > PROBABILITY_TOLERANCE:
        raise MethodContractError(f"{method}: predict_proba rows must sum to 1; row {worst} sums to {sums[worst]:.6f}")


def describe_params(params_type: type[BaseModel]) -> list[tuple[str, str, Any, str]]:
    """(name, type, default, description) of each parameter, for help texts and error messages."""
    rows = []
    for name, info in params_type.model_fields.items():
        plain = isinstance(info.annotation, type) and not get_args(info.annotation)  # int, not list[int]
        annotation = info.annotation.__name__ if plain else str(info.annotation).replace("typing.", "")
        rows.append((name, annotation, info.get_default(call_default_factory=True), info.description or ""))
    return rows


def validate_params(
    method: type[Method], params: BaseModel | Mapping[str, Any] | None, overrides: Mapping[str, Any] | None = None
) -> BaseModel:
    """``method.Params`` from a mapping or instance plus overrides, with errors that list what is valid."""
    if isinstance(params, method.Params):
        values = params.model_dump()
    elif params is None:
        values = {}
    elif isinstance(params, Mapping):
        values = dict(params)
    else:
        raise ConfigError(f"{method.name}: parameters must be a mapping, got {type(params).__name__}")
    values.update(overrides or {})
    known = set(method.Params.model_fields)
    unknown = sorted(set(values) - known)
    valid = ", ".join(f"{n} ({t}, default {d!r})" for n, t, d, _ in describe_params(method.Params))
    if unknown:
        raise ConfigError(f"{method.name}: unknown parameter(s) {unknown}; valid parameters: {valid}")
    fields = method.Params.model_fields
    numeric = {n for n, f in fields.items() if {int, float} & {f.annotation, *get_args(f.annotation)}}
    flags = sorted(n for n, v in values.items() if isinstance(v, bool) and n in numeric)
    if flags:  # pydantic would take true as 1 (--set epochs=true: one epoch, silently)
        raise ConfigError(f"{method.name}: {flags} take numbers, not true/false")
    try:
        return method.Params(**values)
    except ValidationError as error:
        details = "; ".join(
            f"{'.'.join(map(str, e['loc']))}: {e['msg']} (got {e.get('input')!r})" for e in error.errors()
        )
        raise ConfigError(f"{method.name}: invalid parameter(s): {details}") from None
