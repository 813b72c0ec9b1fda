"""The settings of the benchmark's commands (``bench run/render``, ``reproduce``, ``tune``), declared once.

Each field is also the command's option (:func:`clue_ai.settings.cli_options`), so the CLI and the
Python API cannot disagree on a default. Light on imports: the CLI reads it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from clue_ai.settings import (  # noqa: F401 (the defaults re-exported)
    DEFAULT_ARTIFACTS,
    DEFAULT_DB,
    DEFAULT_TEST_SIZE,
    Resources,
    resolve_tracking_uri,
    setting,
)


@dataclass(kw_only=True)
class BenchOptions(Resources):
    """Where the runner reads and writes, and how it executes."""

    profile: str = setting("quick", help="quick, standard, paper, or a profile YAML file.")
    workers: int = setting(1, help="Runs executed in parallel (processes).", type=click.IntRange(min=1))
    data_dir: Path = setting(Path("data"), help="Where the profile's datasets live.", type=click.Path(path_type=Path))
    allow_random_weights: bool = setting(
        False, help="Let the paper profile run with random backbone weights when no ImageNet checkpoint is found."
    )
    simulate_missing: bool = setting(True, help="Simulate a missing profile dataset.", flag="--simulate")
    executor: str = setting(
        "local",
        help="local: this process or a process pool; dask: a Dask cluster.",
        type=click.Choice(["local", "dask"]),
    )
    scheduler: str | None = setting(None, help="Dask scheduler address (tcp://HOST:PORT); none = LocalCluster.")
    threads: int | None = setting(
        None,
        help="Threads per run, the same on every executor (recorded with each run); default: cores ÷ workers.",
        type=click.IntRange(min=1),
    )
    overrides: tuple[str, ...] = setting(
        (),
        help="KEY=VALUE: override a field of the profile (YAML value; repeatable), e.g. --set seeds=2, "
        "--set params.clue-ai.epochs=5, --set datasets.real=PATH (a native dataset or a FAILURE-layout folder).",
        flag="--set",
        multiple=True,
    )
    workdir: Path = Path(".")

    def __post_init__(self) -> None:
        from clue_ai.errors import ConfigError

        super().__post_init__()
        if self.scheduler and self.executor != "dask":
            raise ConfigError("--scheduler needs --executor dask")
        if Path(self.profile).suffix in (".yaml", ".yml"):  # runs are tagged with it: one name for one file
            self.profile = str(Path(self.profile).resolve())

    def loaded_profile(self) -> Any:
        """The profile these options name, with their ``--set`` overrides (a :class:`benchmark.spec.Profile`)."""
        from benchmark.spec import load_profile

        return load_profile(self.profile, self.overrides)

    @property
    def resolved_tracking_uri(self) -> str:
        return resolve_tracking_uri(self.tracking_uri, self.workdir)

    @property
    def artifact_root(self) -> str | None:
        """Local artifact folder beside the default SQLite store; a server keeps its own."""
        if self.tracking_uri:
            return None
        return (self.workdir / DEFAULT_ARTIFACTS).resolve().as_uri()


@dataclass(kw_only=True)
class TuneSettings(Resources):
    """One tuning study: what is tuned on which data, where trials are stored and logged."""

    method: str = setting(help="Registered method name (see `clue-ai methods list`).")
    dataset: Path = setting(help="Native dataset folder.", type=click.Path(path_type=Path))
    n_trials: int | None = setting(10, help="Trials this process runs.", type=click.IntRange(min=1))
    timeout: float | None = setting(
        None, help="Stop starting trials after this many seconds.", type=click.FloatRange(min=0, min_open=True)
    )
    storage: str | None = setting(None, help="Journal file path (default ./optuna-journal.log) or an RDB URL.")
    study: str | None = setting(None, help="Study name (default METHOD-seedSEED); an existing study continues.")
    seed: int = setting(0, help="Split seed; the test split is never used.")
    sampler_seed: int | None = setting(
        None, help="This process's TPE sampler seed (default: a fresh random one, recorded on each trial).", type=int
    )
    folds: int = setting(3, help="Stratified CV folds inside the training split.", type=click.IntRange(min=2))
    test_size: float = DEFAULT_TEST_SIZE
    overrides: dict[str, Any] | None = None
    preprocess: dict[str, Any] | None = None

    @property
    def study_name(self) -> str:
        return self.study or f"{self.method}-seed{self.seed}"
