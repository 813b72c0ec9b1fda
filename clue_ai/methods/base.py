"""The estimator shape every identification method has, and what a method may use (its context).

A method is small and uniform, like a scikit-learn estimator: validated ``Params`` whose defaults
are the paper's, ``fit`` on training episodes, ``predict_proba`` giving ``[n_episodes, n_classes]``
in the order of ``ctx.classes``. It never reads dataset files itself: episodes arrive as
:class:`~clue_ai.data.Episode` objects (frames lazy), and cached backbone features come from
``ctx.features``.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import Any, ClassVar, get_args

import numpy as np
from pydantic import BaseModel, ValidationError

from clue_ai.data.episode import Episode
from clue_ai.errors import ConfigError
from clue_ai.preprocess import PreprocessConfig

Advance = Callable[..., None]


@contextmanager
def no_progress(description: str, total: int | None = None) -> Iterator[Advance]:
    """The default progress reporter: does nothing."""
    yield lambda n=1: None


@dataclass(frozen=True)
class Explanation:
    """Why a method decided as it did for one frame: the image it saw and a class activation map."""

    episode: str
    frame_index: int  # index into the episode's frames
    target: str  # the class explained
    image: np.ndarray  # uint8 [S, S, 3], the cropped frame the backbone saw
    heatmap: np.ndarray  # float32 [S, S] in [0, 1]
    probabilities: dict[str, float]


@dataclass
class MethodContext:
    """Everything a method may use besides its episodes.

    ``report(step, value)`` is how a method publishes an intermediate validation score (one per
    epoch) so a tuner can prune it; it may raise the tuner's prune exception, which the method
    must let through. ``validation`` holds episodes an iterative method may score itself on after
    each epoch for that report (a tuner's cross-validation fold); it must never train on them.
    ``noise_p``/``noise_seed`` are the pixel-dropout noise that ``predict_proba`` applies to the
    frames it sees (the noise experiment); ``fit`` never adds it.
    """

    classes: list[str]
    seed: int = 0
    device: str = "cpu"
    features: Any = None  # clue_ai.features.FeatureStore: cached backbone outputs
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    dataset_fingerprint: str = ""
    noise_p: float = 0.0
    noise_seed: int = 0
    logger: logging.Logger = field(default_factory=lambda: logging.getLogger("clue_ai.method"))
    progress: Callable[[str, int | None], AbstractContextManager[Advance]] = no_progress
    report: Callable[[int, float], None] | None = None
    validation: Sequence[Episode] | None = None


class Method(ABC):
    """Base class of identification methods; subclasses set ``name``, ``Params`` and the two verbs."""

    name: ClassVar[str]
    Params: ClassVar[type[BaseModel]]

    def __init__(self, params: BaseModel | Mapping[str, Any] | None = None, **overrides: Any):
        self.params = validate_params(type(self), params, overrides)

    @property
    def modalities(self) -> tuple[str, ...]:
        """The streams this configured method reads (used to check episodes before fitting)."""
        return tuple(getattr(self.params, "modalities", ()))

    @abstractmethod
    def fit(self, train: Sequence[Episode], ctx: MethodContext) -> None:
        """Learn from the training episodes."""

    @abstractmethod
    def predict_proba(self, episodes: Sequence[Episode], ctx: MethodContext) -> np.ndarray:
        """Class probabilities ``[len(episodes), len(ctx.classes)]``, rows summing to 1."""

    def predict(self, episodes: Sequence[Episode], ctx: MethodContext) -> list[str]:
        """The most probable class of each episode."""
        proba = self.predict_proba(episodes, ctx)
        return [ctx.classes[i] for i in np.argmax(proba, axis=1)]

    @property
    def provenance(self) -> dict[str, Any]:
        """Where pretrained parts came from (e.g. backbone weights); recorded with every result."""
        return {}

    def explain(
        self, episode: Episode, ctx: MethodContext, frame: int | None = None, target: str | None = None
    ) -> Explanation:
        """A class activation map for one frame; methods without one say so."""
        raise ConfigError(f"method {self.name!r} cannot explain its decisions (it has no class activation maps)")

    @classmethod
    def search_space(cls, trial: Any) -> dict[str, Any]:
        """Parameter overrides suggested by an Optuna ``trial``; the default tunes nothing."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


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
    try:
        return method.Params(**values)
    except ValidationError as error:
        details = "; ".join(
            f"{'.'.join(map(str, e['loc']))}: {e['msg']} (got {e.get('input')!r})" for e in error.errors()
        )
        raise ConfigError(f"{method.name}: invalid parameter(s): {details}") from None
