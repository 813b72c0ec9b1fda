"""Progress of long commands: the clock of a bar starts with its work, and simulating a missing dataset shows."""

from __future__ import annotations

import io

import pytest
from rich.console import Console
from rich.progress import Progress

from benchmark.datasets import resolve_dataset
from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec, Profile
from clue_ai.cli.common import Ticker
from clue_ai.data import Dataset


def _bar_to_a_file() -> tuple[Progress, io.StringIO, list[float]]:
    """A bar writing to a file (no terminal: it prints lines) on a clock the test moves."""
    out, clock = io.StringIO(), [0.0]
    console = Console(file=out, force_terminal=False, width=200)
    return Progress(console=console, get_time=lambda: clock[0]), out, clock


def test_the_eta_counts_from_when_the_work_starts_not_from_when_the_bar_appeared():
    bar, out, clock = _bar_to_a_file()
    runs = Ticker(bar, bar.add_task("runs", total=None))
    clock[0] = 600.0  # ten minutes of planning and simulating before the first run
    runs.start(20)
    clock[0] = 660.0
    runs()
    assert out.getvalue().strip() == "runs: 1/20, 1.0 min elapsed, ETA 19.0 min"


def test_work_already_done_when_it_starts_is_not_timed():
    bar, out, clock = _bar_to_a_file()
    episodes = Ticker(bar, bar.add_task("simulating", total=None))
    episodes.start(20, done=10)  # a resumed simulation: 10 episodes on disk
    clock[0] = 60.0
    episodes()
    assert out.getvalue().strip() == "simulating: 11/20, 1.0 min elapsed, ETA 9.0 min"


def test_a_second_task_stays_hidden_until_it_starts():
    bar, _, _ = _bar_to_a_file()
    simulation = Ticker(bar, bar.add_task("runs", total=None)).sibling("simulating episodes")
    assert not bar.tasks[simulation.task].visible
    simulation.start(3)
    assert bar.tasks[simulation.task].visible and bar.tasks[simulation.task].total == 3


class _Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def start(self, total: int, done: int = 0) -> None:
        self.calls.append(("start", total, done))

    def __call__(self, n: int = 1) -> None:
        self.calls.append(("advance", n))


def test_simulating_a_missing_profile_dataset_reports_its_episodes(tmp_path):
    simulate = {"counts": {"OTA": 1, "LOC": 1}, "width": 160, "height": 120}
    profile = Profile(datasets={"sim": {"path": "sim", "simulate": simulate}})
    spec = ExperimentSpec.model_validate(
        {"name": "s", "title": "t", "dataset": "sim", "method": "ipca-hmm", "variants": [{"label": "v"}]}
    )
    progress = _Recorder()
    path = resolve_dataset(spec, profile, BenchOptions(data_dir=tmp_path), progress)
    assert len(Dataset.open(path).ids) == 2
    assert progress.calls == [("start", 2, 0), ("advance", 1), ("advance", 1)]


def test_the_eta_weighs_each_run_by_its_cost():
    bar, out, clock = _bar_to_a_file()
    runs = Ticker(bar, bar.add_task("runs", total=None))
    runs.start(10.0, count=4)  # two average runs, then two noise runs of cost 4 each
    for minute in (1, 2):
        clock[0] = 60.0 * minute
        runs(1.0)
    assert out.getvalue().strip().splitlines()[-1] == "runs: 2/4, 2.0 min elapsed, ETA 8.0 min"  # not 2.0 min
    assert bar.tasks[runs.task].fields["items"] == (2, 4)


def _run(seed: int, variant: str = "full", noise: tuple[float, ...] = (0.0, 0.5), weights: dict | None = None):
    from benchmark.plan import RunConfig

    return RunConfig(
        spec_name="noise", variant=variant, method="clue-ai", params={"variant": variant}, seed=seed,
        weights={"backbone": "vgg16"} if weights is None else weights, dataset_path="d", dataset_fingerprint="f",
        test_size=0.5, preprocess={}, test_noise=list(noise), profile="quick",
    )  # fmt: skip


def test_a_noisy_level_costs_its_test_frames_once_per_episode_not_once_per_seed_and_method():
    from benchmark.work import NOISY_LEVEL_WORK, run_work

    runs = [_run(0), _run(1), _run(2), _run(0, "vision"), _run(1, "vision"), _run(0, "clean", noise=(0.0,))]
    runs.append(_run(0, "no backbone", weights={}))
    work = [run_work(runs)[r.config_hash] for r in runs]
    first, halves = 1 + NOISY_LEVEL_WORK, [1 + NOISY_LEVEL_WORK / 2, 1 + NOISY_LEVEL_WORK / 4]
    assert work == pytest.approx([first, *halves, 1.0, 1.0, 1.0, 1.0])  # a later seed: the episodes not yet tested
