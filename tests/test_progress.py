"""Progress of long commands: the clock of a bar starts with its work, and simulating a missing dataset shows."""

from __future__ import annotations

import io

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
