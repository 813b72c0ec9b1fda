"""Experiment specs and profiles: their schema, loading from YAML, and validation against the registered methods.

A spec (:class:`ExperimentSpec`, one YAML file: the suite's under ``benchmark/specs/``, or any file
anywhere) names its dataset, seeds, split, the variants it compares (a registered method plus
parameter overrides), the test-time noise levels and the outputs to render. A *profile* scales it:
``quick`` (minutes on a laptop CPU), ``standard`` (the paper's n = 500 a row on a CPU) or ``paper`` (10 seeds,
40 epochs, the 249-episode dataset, for a GPU); see ``benchmark/profiles.yaml``. A variant's parameters are
the spec's, then the profile's for its method, then its own (:func:`merged_params`, the one place that order
is written). Turning a spec into runs is :mod:`benchmark.plan`'s job.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from contextlib import suppress
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from clue_ai.errors import ConfigError
from clue_ai.methods import available_methods, get_method, validate_params
from clue_ai.pipeline import FAILURE
from clue_ai.preprocess import PreprocessConfig
from clue_ai.settings import DEFAULT_TEST_SIZE, parse_assignment, read_yaml

SPEC_DIR = Path(__file__).parent / "specs"
PROFILES_FILE = Path(__file__).parent / "profiles.yaml"
METRICS = ("precision", "recall", "f1", "accuracy", "train_seconds", "train_seconds_per_epoch", "test_seconds")
DETECTION_METRICS = ("failure_f1", "balanced_accuracy", "auroc")
"""A ``task: detection`` table's metrics: normal vs failure, from each run's predictions (docs/benchmark.md)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Variant(_Strict):
    """One row of a table or bar of a figure: a method with parameter overrides."""

    label: str = Field(min_length=1)
    method: str | None = None  # defaults to the spec's method
    params: dict[str, Any] = Field(default_factory=dict)
    # what the method is trained on: the dataset's classes, or `binary` (the spec's normal class against
    # `failure`, every other class; train and test relabelled, the split unchanged). Detection specs only.
    train_labels: Literal["classes", "binary"] = "classes"


class Output(_Strict):
    """What to render from the spec's runs."""

    kind: Literal["table", "confusion", "noise_bars", "metric_bars", "gradcam"]
    name: str = Field(min_length=1, description="file stem under reports/tables or reports/figures")
    metrics: list[str] = Field(default_factory=lambda: ["precision", "recall", "f1"])
    variants: list[str] | None = None  # subset of variant labels, in order; None = all
    paper: str | None = None  # key in benchmark/paper_results.yaml
    target_class: str | None = None  # gradcam: the class whose episode is explained

    @field_validator("metrics")
    @classmethod
    def _known_metrics(cls, metrics: list[str]) -> list[str]:
        unknown = [m for m in metrics if m not in METRICS + DETECTION_METRICS]
        if unknown:
            raise ValueError(f"unknown metrics {unknown}; choose from {list(METRICS + DETECTION_METRICS)}")
        return metrics


def checked_noise_levels(levels: list[float]) -> list[float]:
    """Test-time noise levels, distinct, in [0, 1], starting with 0 (the headline level), in hundredths: the
    records key a level's scores by two decimals (:func:`benchmark.records.noise_key`), so 0.12 and 0.125 would
    overwrite each other."""
    bad = [p for p in levels if not 0 <= p <= 1 or abs(round(p, 2) - p) > 1e-9]
    if bad or not levels or levels[0] != 0 or len(set(levels)) != len(levels):
        raise ValueError(
            f"noise levels must be distinct hundredths in [0, 1] starting with 0 (the headline), got {levels}"
        )
    return levels


class ExperimentSpec(_Strict):
    """One experiment (a paper table or figure, or a user's own): what runs, on which data, and what is drawn."""

    name: str = Field(pattern=r"^[a-z0-9_]+$")
    order: int = 100  # position in the report (the paper's order for the suite's specs)
    title: str
    dataset: str = "default"  # a dataset name of the profile, or a path to a native dataset
    seeds: int = Field(10, ge=1)
    test_size: float = Field(DEFAULT_TEST_SIZE, gt=0, lt=1)
    method: str = "clue-ai"
    params: dict[str, Any] = Field(default_factory=dict)  # shared by every variant
    preprocess: dict[str, Any] = Field(default_factory=dict)
    test_noise: list[float] = Field(default_factory=lambda: [0.0])
    test_dataset: str | None = None  # cross-dataset: train on every episode of `dataset`, test on all of this one
    class_map: dict[str, str] | None = None  # model class -> test class ("*": every other), for test_dataset
    optional: bool = False  # skipped, with one line, when the profile does not configure a dataset it names
    reference: str | None = None  # the variant every row is compared with (default: see reference_among)
    task: Literal["identification", "detection"] = "identification"  # detection: normal vs failure, scored
    normal_class: str = Field("SAFE", min_length=1)  # the scoring classes' success class (a test_dataset's own)
    variants: list[Variant] = Field(min_length=1)
    outputs: list[Output] = Field(default_factory=list)
    _origin: str = PrivateAttr("")  # the file it was read from, for error messages (set by the loaders)

    @field_validator("test_noise")
    @classmethod
    def _noise_levels(cls, levels: list[float]) -> list[float]:
        return checked_noise_levels(levels)

    @field_validator("variants")
    @classmethod
    def _unique_labels(cls, variants: list[Variant]) -> list[Variant]:
        labels = [v.label for v in variants]
        duplicates = sorted({label for label in labels if labels.count(label) > 1})
        if duplicates:
            raise ValueError(f"duplicate variant labels {duplicates}")
        return variants

    @model_validator(mode="after")
    def _outputs_name_variants(self) -> ExperimentSpec:
        labels = [v.label for v in self.variants]
        for output in self.outputs:
            missing = [v for v in output.variants or [] if v not in labels]
            if missing:
                raise ValueError(f"output {output.name!r} names variants {missing} that the spec does not define")
        if self.reference is not None and self.reference not in labels:
            raise ValueError(f"reference {self.reference!r} is not one of the variants {labels}")
        if self.class_map is not None and self.test_dataset is None:
            raise ValueError("class_map maps the model's classes onto a test_dataset's: give test_dataset too")
        return self

    @model_validator(mode="after")
    def _task_fits_outputs(self) -> ExperimentSpec:
        """A detection spec draws tables of detection metrics (its default); binary training is detection's."""
        binary = [v.label for v in self.variants if v.train_labels == "binary"]
        if self.task == "identification":
            if binary:
                raise ValueError(f"variants {binary} train on binary labels: only a spec with task: detection can")
            for output in self.outputs:
                detection = [m for m in output.metrics if m in DETECTION_METRICS]
                if detection:
                    raise ValueError(f"output {output.name!r}: metrics {detection} need task: detection")
            return self
        for output in self.outputs:
            if output.kind != "table":
                raise ValueError(f"output {output.name!r}: a task: detection spec renders kind: table only")
            if "metrics" not in output.model_fields_set:
                output.metrics = list(DETECTION_METRICS)
            other = [m for m in output.metrics if m not in DETECTION_METRICS]
            if other:
                raise ValueError(
                    f"output {output.name!r}: metrics {other} are identification's; "
                    f"a task: detection table chooses from {list(DETECTION_METRICS)}"
                )
        if binary and self.normal_class == FAILURE:
            raise ValueError(f"normal_class {FAILURE!r} is the name binary training gives every other class")
        return self

    @property
    def origin(self) -> str:
        """The spec in words, with its file when it was read from one: what to edit when a field is wrong."""
        return self._origin or f"spec {self.name}"

    def located(self, origin: str) -> ExperimentSpec:
        """This spec, knowing where it was read from (set by the loaders)."""
        self._origin = origin
        return self

    def method_of(self, variant: Variant) -> str:
        """The registered method ``variant`` runs: its own, else the spec's."""
        return variant.method or self.method

    def reference_among(self, labels: Sequence[str]) -> tuple[str, str | None]:
        """The row the rows ``labels`` are compared with, and why, in words, when the spec does not say.

        The spec's ``reference:`` key when it has one (no reason: the spec says it); else the first
        variant among ``labels`` whose method is a natural reference (the framework's own model:
        :attr:`clue_ai.methods.Method.natural_reference`) run without overrides (on the dataset's classes); else
        the first of ``labels``.
        """
        if self.reference is not None:
            return self.reference, None
        for variant in self.variants:
            method = self.method_of(variant)
            plain = not variant.params and variant.train_labels == "classes"
            if variant.label in labels and plain and get_method(method).natural_reference:
                return variant.label, f"reference: the first {method} variant without overrides"
        return labels[0], "reference: the first variant"


class DatasetSource(_Strict):
    """Where a profile's named dataset lives and how to simulate it when absent.

    ``path`` (under ``--data-dir`` unless absolute) holds a native dataset, or a folder in the FAILURE
    dataset's layout, which is imported once into ``DATA_DIR/imported/NAME`` (:mod:`benchmark.datasets`).
    """

    path: str
    simulate: dict[str, Any] | None = None  # keyword arguments of clue_ai.sim.generate_dataset


class Profile(_Strict):
    """How a spec is scaled: seeds, test fraction, per-method parameters, datasets, noise levels."""

    seeds: int | None = Field(None, ge=1)  # caps the spec's seed count
    test_size: float | None = Field(None, gt=0, lt=1)  # replaces the specs' test fraction
    params: dict[str, dict[str, Any]] = Field(default_factory=dict)  # per method name
    datasets: dict[str, DatasetSource] = Field(default_factory=dict)
    test_noise: list[float] | None = None  # replaces a noise sweep's levels (specs with one level keep it)
    require_pretrained: bool = False  # refuse to start when a backbone would run with random weights
    # seeds of one variant fitted together by a method that can (CLUE-AI: one stacked computation, each seed's
    # result its own fit's); 1 = one fit at a time. Speed only: not part of any run's identity
    fit_together: int = Field(1, ge=1)
    description: str = ""
    _origin: str = PrivateAttr("the profile")  # where it was read from, for error messages

    @field_validator("test_noise")
    @classmethod
    def _noise_levels(cls, levels: list[float] | None) -> list[float] | None:
        return None if levels is None else checked_noise_levels(levels)

    @field_validator("params")
    @classmethod
    def _registered_methods(cls, params: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        unknown = sorted(set(params) - set(available_methods()))  # a misspelt name would change nothing, silently
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; registered methods: {', '.join(available_methods())}")
        return params

    @property
    def origin(self) -> str:
        """The profile in words, with its file: what to edit when its parameters are wrong."""
        return self._origin

    def located(self, origin: str) -> Profile:
        """This profile, knowing where it was read from (set by the loaders)."""
        self._origin = origin
        return self


def merged_params(spec: ExperimentSpec, variant: Variant, profile: Profile | None = None) -> dict[str, Any]:
    """A variant's parameter overrides: the spec's shared ``params``, then the profile's for the variant's
    method, then the variant's own; a later layer wins."""
    scaled = profile.params.get(spec.method_of(variant), {}) if profile is not None else {}
    return {**spec.params, **scaled, **variant.params}


def variant_params(spec: ExperimentSpec, variant: Variant, profile: Profile | None = None) -> BaseModel:
    """The variant's complete, validated parameters under ``profile``.

    A :class:`ConfigError` says what to fix: ``variant 'LABEL': ...`` when the spec's own parameters
    (or its method) are wrong, ``<the profile and its file>: params.METHOD: ...`` when only the
    profile's parameters make them so.
    """
    try:
        method = get_method(spec.method_of(variant))
        own = validate_params(method, merged_params(spec, variant))
    except ConfigError as error:
        raise ConfigError(f"variant {variant.label!r}: {error}") from None
    if profile is None:
        return own
    try:
        return validate_params(method, merged_params(spec, variant, profile))
    except ConfigError as error:
        raise ConfigError(f"{profile.origin}: params.{error}") from None


def _format_errors(error: ValidationError, file: str) -> list[str]:
    return [f"{file}: {'.'.join(map(str, e['loc'])) or '(top level)'}: {e['msg']}" for e in error.errors()]


def load_profile(name_or_path: str, overrides: Sequence[str] = ()) -> Profile:
    """One of the suite's profiles by name, or a YAML file holding one profile's fields, with ``overrides``
    (``KEY=VALUE``, dotted keys into the profile's fields, YAML values: :func:`apply_overrides`)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        raw, origin, file = read_yaml(path, "profile file") or {}, f"profile file {path}", str(path)
    else:
        profiles = read_yaml(PROFILES_FILE, "profiles file") or {}
        if name_or_path not in profiles:
            raise ConfigError(f"unknown profile {name_or_path!r}; choose from {sorted(profiles)} or give a YAML file")
        raw, origin, file = profiles[name_or_path], f"profile {name_or_path!r} of {PROFILES_FILE}", str(PROFILES_FILE)
    if overrides:
        raw = apply_overrides(raw, overrides)
        origin, file = f"{origin} with --set {' '.join(overrides)}", f"{file} (with --set)"
    try:
        return Profile(**raw).located(origin)
    except ValidationError as error:
        raise ConfigError("\n".join(_format_errors(error, file))) from None


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``raw`` (a profile's fields) with each ``KEY=VALUE`` set: ``seeds=2``, ``params.clue-ai.epochs=5``,
    ``datasets.real=PATH`` (a dataset given as a string is its ``path``). Values parse as YAML."""
    out = copy.deepcopy(dict(raw))
    for item in overrides:
        key, value = parse_assignment(item)
        parts = key.split(".")
        if not all(parts):
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, the key dotted into the profile's fields")
        if parts[0] == "datasets" and len(parts) == 2 and isinstance(value, str):
            value = {"path": value}
        node = out
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise ConfigError(f"--set {item!r}: {'.'.join(parts[: depth + 1])} is not a mapping")
            else:
                child = node[part] = dict(child)
            node = child
        node[parts[-1]] = value
    return out


def resolve_spec_path(name_or_path: str | Path) -> Path:
    """A spec file path, or the name of one of the suite's own specs (``benchmark/specs/NAME.yaml``)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    candidate = SPEC_DIR / f"{name_or_path}.yaml"
    if not candidate.exists():
        known = ", ".join(sorted(p.stem for p in SPEC_DIR.glob("*.yaml")))
        raise ConfigError(f"no spec {name_or_path!r}: not a file, and not one of the suite's specs ({known})")
    return candidate


def suite_specs() -> list[str]:
    """The names of the suite's own specs (``benchmark/specs/*.yaml``), in report order."""
    named = []
    for path in SPEC_DIR.glob("*.yaml"):
        raw = read_yaml(path, "spec file")
        named.append((raw.get("order", 100) if isinstance(raw, dict) else 100, path.stem))
    return [name for _, name in sorted(named)]


def spec_problems(path: Path, profile: Profile | None = None) -> tuple[ExperimentSpec | None, list[str]]:
    """The parsed spec and every problem with it: schema, unknown methods, invalid parameters.

    With ``profile``, every variant's parameters are checked as a run would merge them (spec, profile,
    variant), and a problem only the profile causes names the profile's file. A schema error does not
    hide the variants' own problems: the well-formed variants are checked on the raw YAML too.
    """
    raw = read_yaml(path, "spec file")
    if not isinstance(raw, dict):
        return None, [f"{path}: a spec must be a mapping of fields"]
    try:
        spec = ExperimentSpec(**raw).located(f"spec file {path}")
    except ValidationError as error:
        return None, _format_errors(error, str(path)) + _variant_problems(path, _well_formed_part(raw), profile)
    problems = _variant_problems(path, spec, profile)
    try:
        PreprocessConfig(**spec.preprocess)
    except ValidationError as error:
        problems += _format_errors(error, f"{path}: preprocess")
    return spec, problems


def _well_formed_part(raw: dict[str, Any]) -> ExperimentSpec:
    """The shared method and parameters and the well-formed variants of a spec that fails its schema, unvalidated."""
    variants = []
    for item in raw.get("variants") if isinstance(raw.get("variants"), list) else []:
        with suppress(TypeError, ValidationError):  # a malformed variant is reported by the schema
            variants.append(Variant(**item))
    fields: dict[str, Any] = {"variants": variants}
    if isinstance(raw.get("params"), dict):
        fields["params"] = raw["params"]
    if isinstance(raw.get("method"), str):
        fields["method"] = raw["method"]
    return ExperimentSpec.model_construct(**fields)


def _variant_problems(path: Path, spec: ExperimentSpec, profile: Profile | None) -> list[str]:
    """Unknown methods and invalid parameters of the spec's variants; a profile's problem once, however
    many variants it reaches."""
    problems: list[str] = []
    for variant in spec.variants:
        try:
            variant_params(spec, variant, profile)
        except ConfigError as error:
            message = f"{path}: {error}" if str(error).startswith("variant ") else str(error)
            if message not in problems:
                problems.append(message)
    return problems


def load_spec(name_or_path: str | Path) -> ExperimentSpec:
    """A validated spec; a :class:`ConfigError` lists every problem at once."""
    path = resolve_spec_path(name_or_path)
    spec, problems = spec_problems(path)
    if problems:
        raise ConfigError("\n".join(problems))
    return spec


__all__ = [
    "DETECTION_METRICS",
    "METRICS",
    "DatasetSource",
    "ExperimentSpec",
    "Output",
    "Profile",
    "Variant",
    "load_profile",
    "load_spec",
    "merged_params",
    "resolve_spec_path",
    "spec_problems",
    "suite_specs",
    "variant_params",
]
