"""Run planning and identity: a spec under a profile becomes runs, each hashed by what decides its result.

Expansion gives one :class:`RunConfig` per (variant, seed). Its :attr:`~RunConfig.config_hash` covers
the method, its complete validated parameters, the resolved pretrained weights, the dataset's
fingerprint, the seed, the split, the preprocessing, the noise levels with the corrupted recording's
seed, a cross-dataset spec's test data and a binary-trained row's normal class — never a name or a
path — so a recorded run is recognised, and skipped or copied, whatever spec, profile or folder asks
for it again. :func:`plan` resolves a spec's datasets and weights first.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from benchmark.datasets import SimulationProgress, resolve_dataset
from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec, Profile, variant_params
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError
from clue_ai.features.store import open_store
from clue_ai.methods import Method, get_method
from clue_ai.pipeline import ClassMap, binary_training_class
from clue_ai.preprocess import NOISE_SEED, PreprocessConfig

NOT_IDENTITY = frozenset({"spec_name", "variant", "profile", "dataset_path", "test_dataset_path"})
"""The fields of a run that name or locate it without deciding its result: left out of its hashes."""
HASHED_WHEN_SET = frozenset({"noise_seed", "binary_normal"})
"""Fields added after runs were recorded: hashed only when set, so the runs that do not use them keep their identity."""


class RunConfig(BaseModel):
    """One independent run: a variant on one seed. Everything that determines its result is here."""

    model_config = ConfigDict(frozen=True)

    spec_name: str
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
    noise_seed: int | None = None  # the corrupted recording's (clue_ai.preprocess.NOISE_SEED) when a level is noisy
    test_dataset_path: str | None = None
    test_dataset_fingerprint: str | None = None
    class_map: dict[str, str] | None = None
    binary_normal: str | None = None  # trained and scored on this class vs "failure" (clue_ai.pipeline); None: classes
    explain_class: str | None = None
    profile: str

    @property
    def config_hash(self) -> str:
        """Identifies the run: its result-determining fields (not :data:`NOT_IDENTITY`)."""
        return self._digest(NOT_IDENTITY)

    @property
    def variant_hash(self) -> str:
        """Identifies the variant across its seeds (the parent run)."""
        return self._digest(NOT_IDENTITY | {"seed"})

    def _digest(self, exclude: frozenset[str]) -> str:
        fields = self.model_dump(exclude=exclude)
        hashed = {k: v for k, v in fields.items() if v is not None or k not in HASHED_WHEN_SET}
        return hashlib.sha256(json.dumps(hashed, sort_keys=True, default=str).encode()).hexdigest()[:16]


def expand(
    spec: ExperimentSpec,
    profile_name: str,
    profile: Profile,
    dataset_path: Path,
    fingerprint: str,
    classes: list[str],
    test_dataset: tuple[Path, str] | None = None,
    weights_of: Callable[[Method], dict[str, Any]] = lambda method: {},
    scoring_classes: list[str] | None = None,
) -> list[RunConfig]:
    """The spec's runs under ``profile``: variants × seeds, parameters validated and completed with defaults.

    Seed-major, the order they are handed out in: each round of seeds covers every variant, so two seeds of one
    variant do not extract the same training features side by side, a progress estimate learns every variant's
    cost in the first round, and a stopped reproduction has every row at some seeds rather than some at all.

    ``test_dataset`` is the (path, fingerprint) of a cross-dataset spec's test data; ``weights_of``
    resolves a configured method's pretrained weights (:meth:`Method.resolved_weights`), which are
    part of every run's identity: new checkpoints make the affected runs execute again.
    ``scoring_classes`` are the classes the runs are scored on (a test dataset's; default ``classes``),
    among which a detection spec's ``normal_class`` must be.
    """
    seeds = min(spec.seeds, profile.seeds) if profile.seeds else spec.seeds
    noise = profile.test_noise if profile.test_noise is not None and len(spec.test_noise) > 1 else spec.test_noise
    preprocess = PreprocessConfig(**spec.preprocess).model_dump(mode="json")
    check_normal_class(spec, classes, scoring_classes or classes)
    explain = next((o.target_class for o in spec.outputs if o.kind == "gradcam"), None)
    if explain is not None and explain not in classes:
        raise ConfigError(f"spec {spec.name}: gradcam class {explain!r} is not one of the dataset's classes {classes}")
    variants = []
    for variant in spec.variants:
        method_name = spec.method_of(variant)
        validated = variant_params(spec, variant, profile)
        variants.append(
            (variant, method_name, validated.model_dump(mode="json"), weights_of(get_method(method_name)(validated)))
        )
    runs = []
    for seed in range(seeds):
        for variant, method_name, params, weights in variants:
            runs.append(
                RunConfig(
                    spec_name=spec.name,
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
                    noise_seed=NOISE_SEED if any(p > 0 for p in noise) else None,
                    test_dataset_path=str(test_dataset[0]) if test_dataset else None,
                    test_dataset_fingerprint=test_dataset[1] if test_dataset else None,
                    class_map=spec.class_map,
                    binary_normal=spec.normal_class if variant.train_labels == "binary" else None,
                    explain_class=explain,
                    profile=profile_name,
                )
            )
    return runs


def check_normal_class(spec: ExperimentSpec, classes: list[str], scoring_classes: list[str]) -> None:
    """A detection spec's ``normal_class`` is one of the classes its runs are scored on, and binary training finds
    the training class it means; a :class:`ConfigError` names the spec's file and field otherwise."""
    binary = any(v.train_labels == "binary" for v in spec.variants)
    if spec.task != "detection" and not binary:
        return
    if spec.normal_class not in scoring_classes:
        where = "the test_dataset's" if spec.test_dataset is not None else "the dataset's"
        raise ConfigError(
            f"{spec.origin}: normal_class: {spec.normal_class!r} is not one of the classes the runs are scored on "
            f"({where} {scoring_classes})"
        )
    if binary:
        try:
            binary_training_class(spec.normal_class, classes, ClassMap(spec.class_map) if spec.class_map else None)
        except ConfigError as error:
            raise ConfigError(f"{spec.origin}: normal_class: {error}") from None


def plan(
    spec: ExperimentSpec,
    options: BenchOptions,
    progress: SimulationProgress | None = None,
    profile: Profile | None = None,
) -> list[RunConfig]:
    """The spec's runs, each identified by its config, the datasets' fingerprints and the resolved weights."""
    profile = profile or options.loaded_profile()
    path = resolve_dataset(spec, profile, options, progress)
    dataset = Dataset.open(path)
    test, scoring_classes = None, dataset.classes
    if spec.test_dataset is not None:
        test_path = resolve_dataset(spec, profile, options, progress, spec.test_dataset)
        test_data = Dataset.open(test_path)
        test, scoring_classes = (test_path.resolve(), test_data.fingerprint), test_data.classes
    store = open_store(options)
    return expand(
        spec,
        options.profile,
        profile,
        path.resolve(),
        dataset.fingerprint,
        dataset.classes,
        test,
        weights_of=lambda method: method.resolved_weights(store),
        scoring_classes=scoring_classes,
    )


__all__ = ["NOT_IDENTITY", "RunConfig", "check_normal_class", "expand", "plan"]
