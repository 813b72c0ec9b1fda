"""Where a spec's data comes from: a profile's named dataset (simulated when absent and allowed) or a folder.

Planning resolves a spec's datasets and records their fingerprints; the executor opens them again,
checked against those fingerprints, so a dataset edited between planning and running is refused
rather than silently scored.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec, Profile
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError

log = logging.getLogger("clue_ai.bench")


class SimulationProgress(Protocol):
    """Where simulating a missing dataset reports to (``clue_ai.cli.common.Ticker`` is one)."""

    def start(self, total: int, done: int = 0) -> None: ...

    def __call__(self, n: int = 1) -> None: ...


def resolve_dataset(
    spec: ExperimentSpec,
    profile: Profile,
    options: BenchOptions,
    progress: SimulationProgress | None = None,
    name: str | None = None,
) -> Path:
    """The dataset folder ``name`` (default: the spec's dataset) under the profile, simulated first if absent."""
    name = name or spec.dataset
    source = profile.datasets.get(name)
    if source is None:
        path = Path(name)
        if not (path / "dataset.yaml").is_file():
            raise ConfigError(
                f"spec {spec.name}: dataset {name!r} is neither a dataset of profile "
                f"{options.profile!r} ({sorted(profile.datasets)}) nor a native dataset folder"
            )
        return path
    path = options.data_dir / source.path
    if (path / "dataset.yaml").is_file() and Dataset.open(path).info.fingerprint:
        return path
    if source.simulate is None or not options.simulate_missing:
        raise ConfigError(f"spec {spec.name}: dataset {path} is missing (simulate it with `clue-ai simulate`)")
    from clue_ai.sim import generate_dataset

    log.info("simulating %s into %s", name, path)
    generate_dataset(
        path,
        **{"workers": options.workers, **source.simulate},
        progress=progress,
        on_start=(lambda done, total: progress.start(total, done)) if progress else None,
    )
    return path


def open_checked(path: str, fingerprint: str) -> Dataset:
    """The dataset at ``path``, refused when its fingerprint is no longer the one the run was planned with."""
    dataset = Dataset.open(path)
    if dataset.fingerprint != fingerprint:
        raise ConfigError(
            f"dataset {path} changed since the run was planned "
            f"(fingerprint {dataset.fingerprint}, expected {fingerprint})"
        )
    return dataset


__all__ = ["SimulationProgress", "open_checked", "resolve_dataset"]
