"""Handing runs out across specs (benchmark.dispatch): the next spec starts while one spec's last runs finish,
but a run whose config an earlier spec has still to finish waits, and is then copied, not run twice."""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor

from benchmark.dispatch import DispatchCounts, SpecDispatch, dispatch_specs
from benchmark.plan import RunConfig
from benchmark.settings import BenchOptions
from benchmark.tracking import RunStore


def _run(spec: str, variant: str, seed: int) -> RunConfig:
    return RunConfig(
        spec_name=spec, variant=variant, method="ipca-hmm", params={"n_components": len(variant)}, seed=seed,
        weights={}, dataset_path="d", dataset_fingerprint="f", test_size=0.5, preprocess={}, test_noise=[0.0],
        profile="quick",
    )  # fmt: skip


class TwoWorkers:
    """Two threads that record each batch as a finished seed run, as ``execute_runs`` does, without training:
    the run ``held`` finishes only once ``release`` is set (after at most ``patience`` seconds it fails)."""

    capacity = 2

    def __init__(self, held: str, release: threading.Event, patience: float = 30.0):
        self.held, self.release, self.patience = held, release, patience
        self.pool = ThreadPoolExecutor(2)

    def submit(self, fn, runs, envs) -> Future:
        return self.pool.submit(self._record, runs, envs)

    def _record(self, runs: list[RunConfig], envs: list) -> list[dict[str, float]]:
        if runs[0].config_hash == self.held and not self.release.wait(self.patience):
            raise TimeoutError("the next spec's runs were not handed out while this one ran")
        for run, env in zip(runs, envs, strict=True):
            store = RunStore(env.tracking_uri)
            tags = {**env.tags, "config_hash": run.config_hash, "variant_hash": run.variant_hash, "seed": str(run.seed)}
            with store.child_run(env.experiment_id, env.parent_id, f"{run.variant} · seed {run.seed}", tags) as run_id:
                store.log(run_id, metrics={"f1": 0.5 + run.seed})
        return [{"f1": 0.5 + run.seed} for run in runs]

    def close(self) -> None:
        self.pool.shutdown()


def test_the_next_spec_starts_beside_the_last_run_of_one_and_copies_what_that_run_records(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    options = BenchOptions(tracking_uri=uri, cache_dir=tmp_path / "cache")
    store, counts = RunStore(uri), DispatchCounts()
    first = [_run("first", "xx", seed) for seed in range(3)]
    second = [_run("second", "xx", 2), _run("second", "yyy", 0), _run("second", "yyy", 1)]  # its first: a copy
    submitted: list[tuple[str, str, int]] = []
    release = threading.Event()

    def on_submit(runs: list[RunConfig]) -> None:
        submitted.extend((run.spec_name, run.variant, run.seed) for run in runs)
        if runs[0] == second[-1]:
            release.set()  # the first spec's last run may finish once the second spec's own runs are out

    def dispatch(name: str, runs: list[RunConfig]) -> tuple[SpecDispatch, list[RunConfig]]:
        seeds = {run.variant: 3 for run in runs}
        spec = SpecDispatch(store, store.experiment_id(name), name, {}, 1, options, counts, seeds, on_submit=on_submit)
        return spec, runs

    executor = TwoWorkers(held=first[-1].config_hash, release=release)
    try:
        outcomes = list(dispatch_specs([dispatch("first", first), dispatch("second", second)], executor))
    finally:
        executor.close()
        store.claims.close()
    assert [outcome.error for outcome in outcomes] == [None] * 6
    expected = [("first", "xx", 0), ("first", "xx", 1), ("first", "xx", 2), ("second", "yyy", 0), ("second", "yyy", 1)]
    assert submitted == expected  # the second spec's copy of "xx" seed 2 is never run
    assert (counts.executed, counts.copied) == (5, 1)
    original = {r.data.tags["config_hash"]: r for r in store.finished_runs("first")}[first[-1].config_hash]
    copy = next(r for r in store.finished_runs("second") if r.data.tags["config_hash"] == first[-1].config_hash)
    assert copy.data.tags["copied_from"] == original.info.run_id and copy.data.metrics["f1"] == 2.5
