"""The benchmark runner: specs → planned runs → skip what is recorded → execute the rest → MLflow.

Runs are independent (variant × seed). The driver resolves each spec's dataset (simulating the
profile's default dataset when it is absent and allowed), creates the MLflow experiment and the
variants' parent runs, skips runs whose config hash is already recorded, and hands the rest to an
executor: this process (``workers=1``), a local process pool, or Dask. A failing run is reported
with its config and does not stop the others.

Several drivers may work on one store at once. Each run is claimed (:class:`benchmark.tracking.Claims`)
just before it is submitted, and only then is "already recorded" asked again and the run's unfinished
leftovers (a killed run) deleted; a run another live driver has claimed is left to it. Runs are
submitted as executors free up, so two drivers share a spec's runs rather than one taking them all.
"""

from __future__ import annotations

import logging
import multiprocessing
import subprocess
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from benchmark.execute import RunEnv, execute_run
from benchmark.settings import BenchOptions
from benchmark.spec import Profile, RunConfig, Spec, expand, load_profile, random_weight_methods
from benchmark.threads import default_threads
from benchmark.tracking import Tracker
from clue_ai import __version__
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError
from clue_ai.features.backbones import random_fallback_warnings
from clue_ai.features.store import open_store

log = logging.getLogger("clue_ai.bench")


class SimulationProgress(Protocol):
    """Where simulating a missing dataset reports to (``clue_ai.cli.common.Ticker`` is one)."""

    def start(self, total: int, done: int = 0) -> None: ...

    def __call__(self, n: int = 1) -> None: ...


@dataclass
class RunFailure:
    run: RunConfig
    error: str


@dataclass
class BenchResult:
    planned: int = 0
    skipped: int = 0  # already recorded in the spec's experiment
    copied: int = 0  # recorded by another spec with the same config: copied, not re-run
    executed: int = 0
    claimed_elsewhere: int = 0  # being run by another live process on the same store: left to it
    removed_unfinished: int = 0
    failures: list[RunFailure] = field(default_factory=list)


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def resolve_dataset(
    spec: Spec,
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


def plan(
    spec: Spec, options: BenchOptions, progress: SimulationProgress | None = None, profile: Profile | None = None
) -> list[RunConfig]:
    """The spec's runs, each identified by its config, the datasets' fingerprints and the resolved weights."""
    profile = profile or load_profile(options.profile)
    path = resolve_dataset(spec, profile, options, progress)
    dataset = Dataset.open(path)
    test = None
    if spec.test_dataset is not None:
        test_path = resolve_dataset(spec, profile, options, progress, spec.test_dataset)
        test = (test_path.resolve(), Dataset.open(test_path).fingerprint)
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
    )


def check_pretrained(specs: Sequence[Spec], options: BenchOptions) -> None:
    """A profile that requires pretrained backbones refuses random ones unless ``--allow-random-weights``."""
    profile = load_profile(options.profile)
    if not profile.require_pretrained or options.allow_random_weights:
        return
    store = open_store(options)
    missing = random_weight_methods(list(specs), profile, lambda method: method.resolved_weights(store))
    if missing:
        shown = "; ".join(missing[:4]) + (f"; and {len(missing) - 4} more" if len(missing) > 4 else "")
        raise ConfigError(
            f"profile {options.profile!r} needs ImageNet backbone weights, but these variants would run with random "
            f"ones: {shown}. Give --weights-dir DIR with torchvision's checkpoints (see `clue-ai doctor`), or pass "
            "--allow-random-weights to run with random weights anyway (the report will say so)"
        )


def run_specs(
    specs: Sequence[Spec],
    options: BenchOptions,
    on_run_done: Callable[[RunConfig, str | None], None] | None = None,
    progress: SimulationProgress | None = None,
    on_planned: Callable[[int], None] | None = None,
) -> BenchResult:
    """Plan every spec, then skip, copy and execute spec by spec; ``on_planned(total)``, ``on_run_done(run, error)``.

    Every spec is planned first (simulating a missing dataset, reported to ``progress``), so
    ``on_planned`` gets the whole reproduction's count of runs to do and a progress bar's ETA covers
    all of it. Specs then run one after another so that a later spec finds the runs an earlier one
    recorded: a run whose config hash is finished in another spec's experiment (the paper reuses its
    VGG16-LSTM result in four tables) is copied with its artifacts instead of being trained again.
    """
    check_pretrained(specs, options)  # before any dataset is simulated or opened, before the store exists
    profile = load_profile(options.profile)  # a bad profile fails before any store is created
    tracker = Tracker(options.resolved_tracking_uri, options.artifact_root)
    result = BenchResult()
    base_tags = {
        "git_commit": git_commit(),
        "clue_ai_version": __version__,
        "profile": options.profile,
        "device": options.device,
        # runs executing side by side: the conditions a run's timings were taken in
        "workers": "dask" if options.executor == "dask" else str(max(options.workers, 1)),
    }
    threads = options.threads or default_threads(options.workers)
    pool = _Pool(options)
    try:
        planned = []
        for spec in specs:
            runs = plan(spec, options, progress, profile)
            experiment_id = tracker.experiment_id(spec.name)
            done = tracker.finished_hashes(experiment_id)
            pending = [run for run in runs if run.config_hash not in done]
            result.planned += len(runs)
            result.skipped += len(runs) - len(pending)
            planned.append((spec, runs, experiment_id, pending))
        if on_planned:
            on_planned(result.planned - result.skipped)
        for spec, runs, experiment_id, pending in planned:
            seeds = {label: sum(1 for r in runs if r.variant == label) for label in {r.variant for r in runs}}
            batch = _SpecBatch(tracker, experiment_id, spec.name, base_tags, threads, options, result, seeds)
            for run, error in batch.execute(pending, pool):
                if error is not None:
                    result.failures.append(RunFailure(run, error))
                    log.error(
                        "run failed: %s seed %s of %s (%s): %s", run.variant, run.seed, run.spec, run.config_hash, error
                    )
                if on_run_done:
                    on_run_done(run, error)
    finally:
        pool.close()
        tracker.claims.close()
    return result


@dataclass
class _SpecBatch:
    """One spec's pending runs on one store: claimed, re-checked, copied or submitted, released."""

    tracker: Tracker
    experiment_id: str
    spec: str
    base_tags: dict[str, str]
    threads: int
    options: BenchOptions
    result: BenchResult
    seeds_planned: dict[str, int] = field(default_factory=dict)  # by variant: what the renderer expects
    parents: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.elsewhere = self.tracker.finished_by_hash()

    def execute(self, pending: list[RunConfig], pool: _Pool) -> Iterator[tuple[RunConfig, str | None]]:
        """Yield ``(run, error-or-None)`` for every pending run, at most ``pool.capacity`` in flight."""
        queue = list(pending)
        in_flight: dict[Future, tuple[RunConfig, str]] = {}
        while queue or in_flight:
            while queue and len(in_flight) < pool.capacity:
                run = queue.pop(0)
                claim = self.tracker.claims.acquire(self.experiment_id, run.config_hash)
                if claim is None:  # another live process is on it
                    self.result.claimed_elsewhere += 1
                    yield run, None
                    continue
                env = self._prepare(run)
                if env is None:  # recorded meanwhile, or copied from another spec
                    self.tracker.claims.release(claim)
                    yield run, None
                    continue
                in_flight[pool.submit(run, env)] = (run, claim)
            if not in_flight:
                continue
            finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            for future in finished:
                run, claim = in_flight.pop(future)
                self.tracker.claims.release(claim)
                error = future.exception()
                if error is None:
                    self.result.executed += 1
                yield run, None if error is None else f"{type(error).__name__}: {error}"

    def _prepare(self, run: RunConfig) -> RunEnv | None:
        """Under the run's claim: None if it is recorded (asked again now) or was copied; else its RunEnv."""
        if self.tracker.is_recorded(self.experiment_id, run.config_hash):
            self.result.skipped += 1
            return None
        self.result.removed_unfinished += self.tracker.delete_unfinished(self.experiment_id, run.config_hash)
        if run.variant_hash not in self.parents:
            tags = {**self.base_tags, "variant": run.variant, "method": run.method, "spec": self.spec}
            self.parents[run.variant_hash] = self.tracker.parent_run_id(
                self.experiment_id, run.variant_hash, run.variant, tags
            )
        parent = self.parents[run.variant_hash]
        if run.config_hash in self.elsewhere:
            name = f"{run.variant} · seed {run.seed}"
            tags = {"spec": self.spec, "variant": run.variant, "seeds_planned": self._seeds(run)}
            self.tracker.copy_run(self.elsewhere[run.config_hash], self.experiment_id, parent, name, tags)
            self.result.copied += 1
            return None
        return RunEnv(
            tracking_uri=self.options.resolved_tracking_uri,
            experiment_id=self.experiment_id,
            parent_id=parent,
            cache_dir=str(Path(self.options.cache_dir).resolve()),
            device=self.options.device,
            weights_dir=str(self.options.weights_dir.resolve()) if self.options.weights_dir else None,
            threads=self.threads,
            quiet=logging.getLogger().level >= logging.ERROR,
            warned_backbones=random_fallback_warnings(),
            tags={**self.base_tags, "spec": self.spec, "seeds_planned": self._seeds(run)},
        )

    def _seeds(self, run: RunConfig) -> str:
        return str(self.seeds_planned.get(run.variant, 0))


class _Pool:
    """Where runs execute: this process, a local process pool, or Dask; started on first use.

    On Dask every worker must see the dataset, the feature store and the tracking server at the
    same paths.
    """

    def __init__(self, options: BenchOptions):
        self.options = options
        self._executor = None
        self._dask = None  # the Dask client, once started
        self._closers: list[Callable[[], None]] = []

    @property
    def capacity(self) -> int:
        """How many runs to keep in flight: the workers (the Dask cluster's threads when it has more)."""
        if self._dask is not None:
            return max(self.options.workers, sum(self._dask.nthreads().values()))
        return self.options.workers if self.options.executor == "dask" or self.options.workers > 1 else 1

    def submit(self, run: RunConfig, env: RunEnv) -> Future:
        if self.options.executor != "dask" and self.options.workers <= 1:
            future: Future = Future()
            try:
                future.set_result(execute_run(run, env))
            except Exception as error:  # one failing run must not lose the others
                future.set_exception(error)
            return future
        if self._executor is None:
            self._executor = self._start()
        return self._executor.submit(execute_run, run, env)

    def _start(self):
        if self.options.executor != "dask":
            context = multiprocessing.get_context("spawn")  # torch and forked OpenMP pools do not mix
            executor = ProcessPoolExecutor(max_workers=self.options.workers, mp_context=context)
            self._closers.append(executor.shutdown)
            return executor
        from dask.distributed import Client, LocalCluster

        if self.options.scheduler:
            client = Client(self.options.scheduler)
        else:
            cluster = LocalCluster(
                n_workers=self.options.workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
            self._closers.append(cluster.close)
            client = Client(cluster)
        self._closers.insert(0, client.close)
        self._dask = client
        return client.get_executor(pure=False, retries=0)

    def close(self) -> None:
        for close in self._closers:
            close()
        self._closers.clear()
        self._executor = self._dask = None
