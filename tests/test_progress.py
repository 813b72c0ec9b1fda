"""Progress of long commands: the clock of a bar starts with its work, and simulating a missing dataset shows."""

from __future__ import annotations

import io
import logging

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
    from benchmark.work import NOISY_LEVEL_WORK, run_key, run_work

    runs = [_run(0), _run(1), _run(2), _run(0, "vision"), _run(1, "vision"), _run(0, "clean", noise=(0.0,))]
    runs.append(_run(0, "no backbone", weights={}))
    work = [run_work(runs)[run_key(r)] for r in runs]
    first, halves = 1 + NOISY_LEVEL_WORK, [1 + NOISY_LEVEL_WORK / 2, 1 + NOISY_LEVEL_WORK / 4]
    assert work == pytest.approx([first, *halves, 1.0, 1.0, 1.0, 1.0])  # a later seed: the episodes not yet tested


def test_a_run_a_later_spec_plans_again_is_priced_as_a_copy():
    from benchmark.work import COPY_WORK, run_key, run_work

    first = _run(0, noise=(0.0,))
    again = first.model_copy(update={"spec_name": "detection"})  # the same config hash, planned by a later spec
    assert again.config_hash == first.config_hash
    work = run_work([first, again])
    assert work[run_key(first)] == 1.0 and work[run_key(again)] == COPY_WORK


def test_the_estimate_learns_each_variants_cost_from_its_finished_runs():
    from benchmark.dispatch import RunOutcome
    from benchmark.work import RunningEstimate

    variants = ("heavy", "light", "medium", "unseen")
    heavy, light, medium, unseen = ([_run(s, v, noise=(0.0,)) for s in range(3)] for v in variants)
    estimate = RunningEstimate([*heavy, *light, *medium, *unseen])
    assert estimate.total() == 12.0  # priors only: twelve average runs
    assert estimate.finished(RunOutcome(heavy[0], seconds=300.0)) == 300.0
    assert estimate.finished(RunOutcome(light[0], seconds=50.0, extract_seconds=40.0)) == 50.0  # done: all of it
    assert estimate.finished(RunOutcome(medium[0], seconds=20.0)) == 20.0
    # each variant's two seeds left cost what its first did, less the features it extracted (the light one's
    # other seeds find them in the store: 10 s each); a variant with no run finished costs what the median
    # variant's runs cost (20 s of 300, 10 and 20; their mean, 110, is the heavy variant's pull)
    assert estimate.left() == pytest.approx(2 * 300 + 2 * 10 + 2 * 20 + 3 * 20)
    assert estimate.finished(RunOutcome(heavy[1])) == 0.0  # skipped or copied: nothing to time
    assert estimate.finished(RunOutcome(heavy[2], error="boom", seconds=5.0)) == 0.0  # failed: not learnt from
    assert estimate.done == 370.0 and estimate.total() == pytest.approx(370 + 2 * 10 + 2 * 20 + 3 * 20)


def test_the_eta_follows_a_re_estimated_total():
    bar, out, clock = _bar_to_a_file()
    runs = Ticker(bar, bar.add_task("runs", total=None))
    runs.start(4.0, count=4)  # four average runs, in units of prior
    clock[0] = 60.0
    runs(30.0, total=300.0)  # the first took 30 s of run time: the other three are now expected at 90 s each
    assert out.getvalue().strip().splitlines()[-1] == "runs: 1/4, 1.0 min elapsed, ETA 9.0 min"
    clock[0] = 90.0
    runs(0.0, total=300.0)  # a copied run: one more item, no work
    assert bar.tasks[runs.task].fields["items"] == (2, 4) and bar.tasks[runs.task].completed == 30.0


def test_a_terminals_bar_shows_the_same_eta_as_the_log_lines():
    from clue_ai.cli.common import RemainingColumn

    bar, _, clock = _bar_to_a_file()
    runs = Ticker(bar, bar.add_task("runs", total=None))
    runs.start(4.0, count=4)
    assert RemainingColumn().render(bar.tasks[0]).plain == "-:--:--"  # nothing timed yet
    clock[0] = 60.0
    runs(30.0, total=300.0)
    assert RemainingColumn().render(bar.tasks[0]).plain == "0:09:00"  # the log line's ETA, not a 30 s window's


def test_a_resumed_reproduction_starts_from_what_its_store_recorded():
    from benchmark.dispatch import RunOutcome
    from benchmark.work import COPY_WORK, Recorded, RunningEstimate

    heavy, light = ([_run(s, v, noise=(0.0,)) for s in range(3, 5)] for v in ("heavy", "light"))
    copy = _run(0, "heavy", noise=(0.0,)).model_copy(update={"spec_name": "time"})  # its config is recorded
    costs = {heavy[0].variant_hash: [(310.0, 10.0), (300.0, 0.0)]}  # two seeds of the heavy variant ran before
    estimate = RunningEstimate([*heavy, *light, copy], Recorded(costs, frozenset({copy.config_hash})))
    # the heavy variant's seeds left cost what its recorded ones did, extraction aside; the light one, unseen,
    # the median variant's: the heavy one's as yet
    # (the copy of a recorded run: a copy's prior, at its variant's rate)
    assert estimate.left() == pytest.approx(4 * 300 + COPY_WORK * 300)
    estimate.finished(RunOutcome(light[0], seconds=20.0))
    assert estimate.done == 20.0 and estimate.left() == pytest.approx(2 * 300 + 20 + COPY_WORK * 300)


def test_a_run_in_flight_counts_its_seconds_and_bounds_its_unseen_variants_cost():
    from benchmark.dispatch import RunOutcome
    from benchmark.work import RunningEstimate

    light = [_run(s, "light", noise=(0.0,)) for s in range(2)]
    heavy = [_run(s, "heavy", noise=(0.0,), weights={}) for s in range(3)]  # no backbone: extracts no features
    estimate = RunningEstimate([*light, *heavy])
    estimate.started([light[0]], at=0.0)
    assert estimate.done_by(10.0) == 0.0 and estimate.left(10.0) == 5.0  # no seconds known yet: units of prior
    estimate.finished(RunOutcome(light[0], seconds=20.0))
    estimate.started([heavy[0]], at=20.0)
    # 10 s in, the heavy run is below what the median variant's runs take: it is expected to take 20 s
    assert estimate.done_by(30.0) == 30.0 and estimate.left(30.0) == pytest.approx(20 + 10 + 2 * 20)
    # 200 s in, its variant costs at least that a run: the other two seeds are expected at 200 s each, not 20
    assert estimate.done_by(220.0) == 220.0 and estimate.left(220.0) == pytest.approx(20 + 0 + 2 * 200)
    assert estimate.total(220.0) == pytest.approx(estimate.done_by(220.0) + estimate.left(220.0))
    estimate.finished(RunOutcome(heavy[0], seconds=250.0))  # once one has finished, its seconds say it
    assert estimate.done_by(300.0) == 270.0 and estimate.left(300.0) == pytest.approx(20 + 2 * 250)


def test_a_run_that_may_be_extracting_its_features_bounds_nothing_and_a_batch_shares_its_seconds():
    from benchmark.dispatch import RunOutcome
    from benchmark.work import RunningEstimate

    light = [_run(s, "light", noise=(0.0,), weights={"backbone": "alexnet"}) for s in range(2)]
    vgg = [_run(s, "vgg", noise=(0.0,)) for s in range(3)]  # the first on VGG16 features extracts them
    estimate = RunningEstimate([*light, *vgg])
    estimate.finished(RunOutcome(light[0], seconds=20.0))
    estimate.started([vgg[0]], at=0.0)
    assert estimate.left(500.0) == pytest.approx(20 + 0 + 2 * 20)  # its 500 s say nothing of its other seeds
    estimate.started(vgg[1:], at=500.0)  # two seeds in one batch: each credited half its seconds
    assert estimate.done_by(600.0) == pytest.approx(20 + 600 + 2 * 50)
    estimate.finished(RunOutcome(vgg[0], seconds=600.0, extract_seconds=560.0))
    # VGG16's features are in the store now: the batch's 50 s a run bound the variant no more than its finished
    # seed does (40 s without extracting), and the light seed left costs its 20 s
    assert estimate.left(600.0) == pytest.approx(20 + 0 + 0)


def test_the_runs_bar_re_estimates_while_a_run_is_in_flight_and_stops_with_the_runs(monkeypatch):
    import threading
    import time

    import click

    from benchmark import runner
    from benchmark.dispatch import RunOutcome
    from benchmark.work import Recorded
    from clue_ai.cli import bench, common

    first, second = _run(0, "a", noise=(0.0,)), _run(0, "b", noise=(0.0,), weights={})
    updates: list[tuple[float, bool]] = []
    update = common.Ticker.update

    def recording(self, done: float, total: float, item: bool = False) -> None:
        updates.append((done, item))
        update(self, done, total, item)

    monkeypatch.setattr(common.Ticker, "update", recording)
    monkeypatch.setattr(bench, "ESTIMATE_REFRESH_S", 0.01)
    flight = []

    def run_specs(specs, options, on_run_done, progress, on_planned, on_runs_started):
        on_planned([first, second], Recorded())
        on_runs_started([first])
        on_run_done(RunOutcome(first, seconds=1.0))
        started = time.monotonic()
        on_runs_started([second])
        time.sleep(0.3)  # the second run in flight: the refresher credits its seconds so far
        flight.append(time.monotonic() - started)
        on_run_done(RunOutcome(second, seconds=flight[0]))
        return runner.BenchResult(planned=2, executed=2)

    monkeypatch.setattr(runner, "run_specs", run_specs)
    with click.Context(click.Command("bench")):
        assert bench._run([], None)
    in_flight = [done for done, item in updates if not item and done > 1.0]
    assert in_flight and max(in_flight) <= 1.0 + flight[0]  # between the runs' ends: 1 s and the second's so far
    assert [item for _, item in updates].count(True) == 2
    time.sleep(0.05)
    assert not any(thread.name == "runs-estimate" for thread in threading.enumerate())  # stopped with the runs


def test_the_last_reports_prices_make_an_unseen_heavy_variant_cost_what_it_did_there(tmp_path):
    """Before any of its runs has started, a variant the last report priced at eight typical runs costs eight."""
    import json

    from benchmark.dispatch import RunOutcome
    from benchmark.work import RunningEstimate, reported_costs, run_key, run_work

    light, medium, heavy = ([_run(s, v, noise=(0.0,)) for s in range(2)] for v in ("light", "medium", "heavy"))
    new = _run(0, "new since", noise=(0.0,))  # a variant the report does not price: a typical run
    summary = tmp_path / "report.json"
    prices = {"noise": {"light": 10.0, "medium": 20.0, "heavy": 160.0, "gone": 1.0}}
    summary.write_text(json.dumps({"profile": "quick", "run_seconds": prices}))
    reported = reported_costs(summary, "quick")
    assert reported[("noise", "heavy")] == 160.0 and reported_costs(summary, "standard") == {}  # another profile
    work = run_work([*light, *medium, *heavy, new], reported=reported)
    assert [work[run_key(r)] for r in (light[0], medium[1], heavy[0], new)] == [0.5, 1.0, 8.0, 1.0]
    estimate = RunningEstimate([*light, *medium, *heavy, new], reported=reported)
    estimate.finished(RunOutcome(light[0], seconds=12.0))
    estimate.finished(RunOutcome(medium[0], seconds=24.0))
    # 24 s per typical run, learnt from the two finished variants: the heavy one's seeds 8 × 24 each, not 24
    assert estimate.left() == pytest.approx(12 + 24 + 2 * 8 * 24 + 24)
    assert estimate.left() > RunningEstimate([*light, *medium, *heavy, new]).left() + 5 * 24  # unpriced: too little


def test_a_report_json_that_cannot_be_read_is_named_and_prices_nothing(tmp_path, caplog):
    from benchmark.work import reported_costs

    caplog.set_level(logging.WARNING, logger="benchmark.work")  # whatever level an earlier CLI test left the root at
    assert reported_costs(tmp_path / "absent.json", "quick") == {}
    summary = tmp_path / "report.json"
    summary.write_text('{"profile": "quick", "run_seconds": {"noise": ["not", "a mapping"]}}')
    assert reported_costs(summary, "quick") == {}
    assert f"{summary}: not read for the progress estimate" in caplog.text
    summary.write_text('{"profile": "quick"}')  # rendered before reports priced their variants
    assert reported_costs(summary, "quick") == {}
