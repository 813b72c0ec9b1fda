"""Where a spec's data comes from: a profile's named dataset (simulated when absent and allowed) or a folder.

A named dataset's path may also be a folder in the FAILURE dataset's layout (``clue-ai import failure``
reads it): it is imported once, with the outcome classes (success/failure), into ``DATA_DIR/imported/NAME``,
and found there again while it still comes from that folder. A spec marked ``optional`` whose datasets the
profile does not configure is skipped with one line (:func:`unconfigured`), not failed.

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
        if not is_native(path):
            raise ConfigError(
                f"spec {spec.name}: dataset {name!r} is neither a dataset of profile "
                f"{options.profile!r} ({sorted(profile.datasets)}) nor a native dataset folder"
            )
        return path
    path = options.data_dir / source.path
    if is_native(path) and Dataset.open(path).info.fingerprint:
        return path
    if path.is_dir() and is_failure_layout(path):
        return imported_failure(path, options.data_dir / "imported" / name, f"spec {spec.name}: dataset {name!r}")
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


def is_native(path: Path) -> bool:
    return (path / "dataset.yaml").is_file()


def is_failure_layout(path: Path) -> bool:
    """Whether ``path`` holds the FAILURE dataset's frame folders (at the top or nested as its zips nest them)."""
    from clue_ai.errors import DataError
    from clue_ai.importers.failure import find_rgb_dir

    try:
        find_rgb_dir(path)
    except (DataError, ConfigError):
        return False
    return True


def imported_failure(raw: Path, target: Path, what: str) -> Path:
    """The native import of the FAILURE-layout folder ``raw`` in ``target``: made now if absent, reused while it
    was imported from ``raw``; a ``target`` holding another import is a clear error, never overwritten."""
    from clue_ai.importers.common import execute
    from clue_ai.importers.failure import plan_failure

    if is_native(target):
        origin = Dataset.open(target).info.provenance.get("path")
        if origin == str(raw.resolve()):
            return target
        raise ConfigError(
            f"{what}: {target} holds an import of {origin}, not of {raw}: delete it or give the dataset another name"
        )
    log.info("importing the FAILURE-layout folder %s into %s", raw, target)
    execute(plan_failure(raw), target, name=target.name)
    return target


def unconfigured(spec: ExperimentSpec, profile: Profile) -> str | None:
    """Why an ``optional`` spec cannot run under ``profile`` (a dataset it names is not configured), else None."""
    if not spec.optional:
        return None
    names = [spec.dataset] + ([spec.test_dataset] if spec.test_dataset else [])
    missing = [n for n in names if n not in profile.datasets and not is_native(Path(n))]
    if not missing:
        return None
    given = " ".join(f"--set datasets.{n}=PATH" for n in missing)
    return (
        f"skipped: the profile configures no dataset {', '.join(repr(n) for n in missing)} "
        f"(give one with {given}: a native dataset or a FAILURE-layout folder)"
    )


def open_checked(path: str, fingerprint: str) -> Dataset:
    """The dataset at ``path``, refused when its fingerprint is no longer the one the run was planned with."""
    dataset = Dataset.open(path)
    if dataset.fingerprint != fingerprint:
        raise ConfigError(
            f"dataset {path} changed since the run was planned "
            f"(fingerprint {dataset.fingerprint}, expected {fingerprint})"
        )
    return dataset


__all__ = [
    "SimulationProgress",
    "imported_failure",
    "is_failure_layout",
    "open_checked",
    "resolve_dataset",
    "unconfigured",
]
