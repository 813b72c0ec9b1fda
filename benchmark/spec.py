"""Experiment specs: one YAML per paper table or figure, validated, scaled by a profile, expanded into runs.

A spec names its dataset, seeds, split, the variants it compares (a registered method plus
parameter overrides), the test-time noise levels and the outputs to render. A *profile* scales it:
``paper`` (10 seeds, 40 epochs, the 249-episode dataset) or ``quick`` (minutes on a laptop CPU);
see ``benchmark/profiles.yaml``. Expansion gives one :class:`RunConfig` per (variant, seed), each
with a hash of everything that determines its result, so recorded runs are recognised and skipped.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from clue_ai.errors import ConfigError
from clue_ai.methods import Method, get_method, validate_params
from clue_ai.preprocess import PreprocessConfig

SPEC_DIR = Path(__file__).parent / "specs"
PROFILES_FILE = Path(__file__).parent / "profiles.yaml"
METRICS = ("precision", "recall", "f1", "accuracy", "train_seconds", "train_seconds_per_epoch", "test_seconds")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Variant(_Strict):
    """One row of a table or bar of a figure: a method with parameter overrides."""

    label: str = Field(min_length=1)
    method: str | None = None  # defaults to the spec's method
    params: dict[str, Any] = Field(default_factory=dict)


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
        unknown = [m for m in metrics if m not in METRICS]
        if unknown:
            raise ValueError(f"unknown metrics {unknown}; choose from {list(METRICS)}")
        return metrics


def checked_noise_levels(levels: list[float]) -> list[float]:
    """Test-time noise levels, distinct, in [0, 1], starting with 0 (the headline level)."""
    bad = [p for p in levels if not 0 <= p <= 1]
    if bad or not levels or levels[0] != 0 or len(set(levels)) != len(levels):
        raise ValueError(f"noise levels must be distinct, in [0, 1] and start with 0 (the headline), got {levels}")
    return levels


class Spec(_Strict):
    name: str = Field(pattern=r"^[a-z0-9_]+$")
    order: int = 100  # position in the report (the paper's order for the suite's specs)
    title: str
    dataset: str = "default"  # a dataset name of the profile, or a path to a native dataset
    seeds: int = Field(10, ge=1)
    test_size: float = Field(0.2, gt=0, lt=1)
    method: str = "clue-ai"
    params: dict[str, Any] = Field(default_factory=dict)  # shared by every variant
    preprocess: dict[str, Any] = Field(default_factory=dict)
    test_noise: list[float] = Field(default_factory=lambda: [0.0])
    test_dataset: str | None = None  # cross-dataset: train on every episode of `dataset`, test on all of this one
    class_map: dict[str, str] | None = None  # model class -> test class ("*": every other), for test_dataset
    reference: str | None = None  # the variant every row is compared with (default: the full CLUE-AI model)
    variants: list[Variant] = Field(min_length=1)
    outputs: list[Output] = Field(default_factory=list)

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
    def _outputs_name_variants(self) -> Spec:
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


class DatasetSource(_Strict):
    """Where a profile's named dataset lives and how to simulate it when absent."""

    path: str
    simulate: dict[str, Any] | None = None  # keyword arguments of clue_ai.sim.generate_dataset


class Profile(_Strict):
    seeds: int | None = Field(None, ge=1)  # caps the spec's seed count
    test_size: float | None = Field(None, gt=0, lt=1)  # replaces the specs' test fraction
    params: dict[str, dict[str, Any]] = Field(default_factory=dict)  # per method name
    datasets: dict[str, DatasetSource] = Field(default_factory=dict)
    test_noise: list[float] | None = None  # replaces a noise sweep's levels (specs with one level keep it)
    require_pretrained: bool = False  # refuse to start when a backbone would run with random weights
    description: str = ""

    @field_validator("test_noise")
    @classmethod
    def _noise_levels(cls, levels: list[float] | None) -> list[float] | None:
        return None if levels is None else checked_noise_levels(levels)


class RunConfig(BaseModel):
    """One independent run: a variant on one seed. Everything that determines its result is here."""

    model_config = ConfigDict(frozen=True)

    spec: str
    variant: str
    method: str
    params: dict[str, Any]
    weights: dict[str, Any] = Field(default_factory=dict)  # the resolved backbone weights (file hash or random seed)
    seed: int
    dataset_path: str
    dataset_fingerprint: str
    test_size: float
    preprocess: dict[str, Any]
    test_noise: list[float]
    test_dataset_path: str | None = None
    test_dataset_fingerprint: str | None = None
    class_map: dict[str, str] | None = None
    explain_class: str | None = None
    profile: str

    @property
    def config_hash(self) -> str:
        """SHA-256 of the result-determining fields (not the spec or profile name, not paths)."""
        keyed = self.model_dump(exclude={"spec", "variant", "profile", "dataset_path", "test_dataset_path"})
        return hashlib.sha256(json.dumps(keyed, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def variant_hash(self) -> str:
        """Identifies the variant across its seeds (the parent run)."""
        keyed = self.model_dump(exclude={"spec", "variant", "profile", "dataset_path", "test_dataset_path", "seed"})
        return hashlib.sha256(json.dumps(keyed, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _format_errors(error: ValidationError, file: str) -> list[str]:
    return [f"{file}: {'.'.join(map(str, e['loc'])) or '(top level)'}: {e['msg']}" for e in error.errors()]


def _read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such spec file") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: invalid YAML: {error}") from None


def load_profiles(path: Path = PROFILES_FILE) -> dict[str, Profile]:
    raw = _read_yaml(path) or {}
    try:
        return {name: Profile(**body) for name, body in raw.items()}
    except ValidationError as error:
        raise ConfigError("\n".join(_format_errors(error, str(path)))) from None


def load_profile(name_or_path: str) -> Profile:
    """One of the suite's profiles by name, or a YAML file holding one profile's fields."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        raw = _read_yaml(path) or {}
        try:
            return Profile(**raw)
        except ValidationError as error:
            raise ConfigError("\n".join(_format_errors(error, str(path)))) from None
    profiles = load_profiles()
    if name_or_path not in profiles:
        raise ConfigError(f"unknown profile {name_or_path!r}; choose from {sorted(profiles)} or give a YAML file")
    return profiles[name_or_path]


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
        raw = _read_yaml(path)
        named.append((raw.get("order", 100) if isinstance(raw, dict) else 100, path.stem))
    return [name for _, name in sorted(named)]


def spec_problems(path: Path) -> tuple[Spec | None, list[str]]:
    """The parsed spec and every problem with it: schema, unknown methods, invalid parameters.

    A schema error does not hide the variants' own problems: those are checked on the raw YAML too.
    """
    raw = _read_yaml(path)
    if not isinstance(raw, dict):
        return None, [f"{path}: a spec must be a mapping of fields"]
    try:
        spec = Spec(**raw)
    except ValidationError as error:
        return None, _format_errors(error, str(path)) + _variant_problems(path, raw)
    problems = _variant_problems(path, raw)
    try:
        PreprocessConfig(**spec.preprocess)
    except ValidationError as error:
        problems += _format_errors(error, f"{path}: preprocess")
    return spec, problems


def _variant_problems(path: Path, raw: dict[str, Any]) -> list[str]:
    """Unknown methods and invalid parameters of the variants that are themselves well formed."""
    shared = raw.get("params") if isinstance(raw.get("params"), dict) else {}
    default_method = raw.get("method") if isinstance(raw.get("method"), str) else Spec.model_fields["method"].default
    problems = []
    for item in raw.get("variants") if isinstance(raw.get("variants"), list) else []:
        try:
            variant = Variant(**item) if isinstance(item, dict) else None
        except ValidationError:
            variant = None  # already reported by the schema
        if variant is None:
            continue
        try:
            method = get_method(variant.method or default_method)
            validate_params(method, {**shared, **variant.params})
        except ConfigError as error:
            problems.append(f"{path}: variant {variant.label!r}: {error}")
    return problems


def load_spec(name_or_path: str | Path) -> Spec:
    """A validated spec; a :class:`ConfigError` lists every problem at once."""
    path = resolve_spec_path(name_or_path)
    spec, problems = spec_problems(path)
    if problems:
        raise ConfigError("\n".join(problems))
    return spec


def random_weight_methods(
    specs: list[Spec], profile: Profile, resolve: Callable[[Method], dict[str, Any]]
) -> list[str]:
    """The variants (spec / label / backbone) whose configured method would fall back to random weights."""
    found = []
    for spec in specs:
        for variant in spec.variants:
            name = variant.method or spec.method
            overrides = {**spec.params, **profile.params.get(name, {}), **variant.params}
            method = get_method(name)(overrides)
            weights = resolve(method)
            if weights.get("weights") == "random" and overrides.get("pretrained") != "random":
                found.append(f"{spec.name} / {variant.label} ({weights.get('backbone')})")
    return found


def expand(
    spec: Spec,
    profile_name: str,
    profile: Profile,
    dataset_path: Path,
    fingerprint: str,
    classes: list[str],
    test_dataset: tuple[Path, str] | None = None,
    weights_of: Callable[[Method], dict[str, Any]] = lambda method: {},
) -> list[RunConfig]:
    """The spec's runs under ``profile``: variants × seeds, parameters validated and completed with defaults.

    ``test_dataset`` is the (path, fingerprint) of a cross-dataset spec's test data; ``weights_of``
    resolves a configured method's pretrained weights (:meth:`Method.resolved_weights`), which are
    part of every run's identity: new checkpoints make the affected runs execute again.
    """
    seeds = min(spec.seeds, profile.seeds) if profile.seeds else spec.seeds
    noise = profile.test_noise if profile.test_noise is not None and len(spec.test_noise) > 1 else spec.test_noise
    preprocess = PreprocessConfig(**spec.preprocess).model_dump(mode="json")
    explain = next((o.target_class for o in spec.outputs if o.kind == "gradcam"), None)
    if explain is not None and explain not in classes:
        raise ConfigError(f"spec {spec.name}: gradcam class {explain!r} is not one of the dataset's classes {classes}")
    runs = []
    for variant in spec.variants:
        method_name = variant.method or spec.method
        method = get_method(method_name)
        overrides = {**spec.params, **profile.params.get(method_name, {}), **variant.params}
        validated = validate_params(method, overrides)
        params = validated.model_dump(mode="json")
        weights = weights_of(method(validated))
        for seed in range(seeds):
            runs.append(
                RunConfig(
                    spec=spec.name,
                    variant=variant.label,
                    method=method_name,
                    params=params,
                    weights=weights,
                    seed=seed,
                    dataset_path=str(dataset_path),
                    dataset_fingerprint=fingerprint,
                    test_size=profile.test_size or spec.test_size,
                    preprocess=preprocess,
                    test_noise=list(noise),
                    test_dataset_path=str(test_dataset[0]) if test_dataset else None,
                    test_dataset_fingerprint=test_dataset[1] if test_dataset else None,
                    class_map=spec.class_map,
                    explain_class=explain,
                    profile=profile_name,
                )
            )
    return runs


__all__ = [
    "METRICS",
    "DatasetSource",
    "Output",
    "Profile",
    "RunConfig",
    "Spec",
    "Variant",
    "expand",
    "load_profile",
    "load_profiles",
    "load_spec",
    "resolve_spec_path",
    "spec_problems",
    "suite_specs",
]
