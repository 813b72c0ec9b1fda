"""``clue-ai bench`` (run, validate, render experiment specs) and ``clue-ai reproduce`` (all of them + report)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import click

from clue_ai.cli.common import OutputPath, progress_bar, state
from clue_ai.errors import ConfigError
from clue_ai.settings import cli_options, from_cli


def _options(**values):
    """The runner's settings from the parsed options (declared once, in ``benchmark.settings.BenchOptions``)."""
    from benchmark.settings import BenchOptions

    return from_cli(BenchOptions, values)


def run_options(func):
    """The options every running command shares: the fields of ``BenchOptions``."""
    from benchmark.settings import BenchOptions

    return cli_options(BenchOptions)(func)


ESTIMATE_REFRESH_S = 5.0
"""How often the runs' bar re-estimates while runs are in flight (their seconds so far: :mod:`benchmark.work`)."""


def _run(specs, options, report: Path | None = None) -> bool:
    """Run the specs with a progress bar (its estimate priced by ``report``, the ``report.json`` about to be
    rendered again, where it is of the same profile); print a summary; True when no run failed."""
    from benchmark.runner import run_specs
    from benchmark.work import RunningEstimate, reported_costs

    out = state().out
    estimate: RunningEstimate | None = None
    lock, stopped = threading.Lock(), threading.Event()  # the estimate is read by the refresher, changed here

    def show(item: bool = False) -> None:  # under the lock
        now = time.monotonic()
        advance.update(estimate.done_by(now), estimate.total(now), item)

    def refresh() -> None:
        while not stopped.wait(ESTIMATE_REFRESH_S):
            with lock:
                show()

    def planned(runs, recorded) -> None:  # the bar counts runs; its ETA weighs each by its cost, learnt as they finish
        nonlocal estimate
        prices = reported_costs(report, options.profile) if report is not None else {}
        estimate = RunningEstimate(runs, recorded, prices)
        advance.start(estimate.total(), count=len(runs))
        threading.Thread(target=refresh, name="runs-estimate", daemon=True).start()

    def started(runs) -> None:
        with lock:
            estimate.started(runs, time.monotonic())

    def done(outcome) -> None:
        with lock:
            estimate.finished(outcome)
            show(item=True)

    with progress_bar("runs", None) as advance:
        try:
            result = run_specs(
                specs,
                options,
                on_run_done=done,
                progress=advance.sibling("simulating episodes"),  # shown only when a profile dataset is simulated
                on_planned=planned,
                on_runs_started=started,
            )
        finally:
            stopped.set()  # before the bar closes
    out.print(
        f"{result.planned} runs planned, {result.skipped} already recorded, {result.copied} copied from other specs, "
        f"{result.executed} executed, "
        f"{len(result.failures)} failed"
        + (f", {result.claimed_elsewhere} left to other processes" if result.claimed_elsewhere else "")
        + (f", {result.removed_unfinished} unfinished removed" if result.removed_unfinished else ""),
        markup=False,
    )
    for failure in result.failures:
        out.print(
            f"FAILED {failure.run.spec_name} / {failure.run.variant} / seed {failure.run.seed} "
            f"(config {failure.run.config_hash}, method {failure.run.method}, params {failure.run.params}): "
            f"{failure.error}",
            markup=False,
        )
    return not result.failures


@click.group("bench")
def bench_group() -> None:
    """Run, validate and render experiment specs (one per paper table or figure)."""


@bench_group.command("validate")
@click.argument("specs", nargs=-1, required=True)
@click.option(
    "--profile",
    default=None,
    help="Also check every variant's parameters as this profile (quick, standard, paper, or a YAML file) merges them.",
)
def validate(specs: tuple[str, ...], profile: str | None) -> None:
    """Check SPEC files (anywhere, or names of the suite's specs) and list every error."""
    from benchmark.spec import load_profile, resolve_spec_path, spec_problems

    scale = load_profile(profile) if profile is not None else None
    problems = []
    for name in specs:
        _, found = spec_problems(resolve_spec_path(name), scale)
        problems += [problem for problem in found if problem not in problems]
    out = state().out
    for problem in problems:
        out.print(problem, markup=False)
    if problems:
        out.print(f"{len(problems)} problem(s)", markup=False)
        raise SystemExit(1)
    out.print(f"ok: {len(specs)} spec(s) valid" + (f" under profile {profile}" if profile else ""), markup=False)


@bench_group.command("run")
@click.argument("specs", nargs=-1, required=True)
@run_options
def run(specs, **run_settings) -> None:
    """Run SPECS (spec files anywhere, or suite spec names): every variant × seed not yet recorded in MLflow."""
    from benchmark.spec import load_spec

    options = _options(**run_settings)
    if not _run([load_spec(s) for s in specs], options):
        raise SystemExit(1)


@bench_group.command("render")
@click.argument("specs", nargs=-1)
@click.option("--out", type=OutputPath("folder"), default=Path("reports"), show_default=True, help="Report folder.")
@run_options
def render(specs, out, **run_settings) -> None:
    """Render tables, figures and the report index for SPECS (spec files or suite names; default: the suite's).

    Reads MLflow only: the datasets need not be on this machine.
    """
    from benchmark.spec import load_spec, suite_specs

    options = _options(**{**run_settings, "simulate_missing": False})
    index = _render([load_spec(s) for s in specs or suite_specs()], options, out)
    state().out.print(str(index), markup=False)


_markdown_out = click.option(
    "--out",
    type=OutputPath("file", (".md",)),
    default=None,
    help="Markdown file to write (and a CSV beside it with the same name); default: print the Markdown.",
)
"""The ``--out`` of the commands that set report folders side by side (``compare``, ``pool``)."""


@bench_group.command("compare")
@click.argument("report_a", type=click.Path(path_type=Path))
@click.argument("report_b", type=click.Path(path_type=Path))
@_markdown_out
@click.option(
    "--pool",
    is_flag=True,
    help="Also combine each comparison's two tests (fixed effect): only for reports of independent dataset draws "
    "(different dataset seeds), not one seed simulated on two machines.",
)
def compare(report_a: Path, report_b: Path, out: Path | None, pool: bool) -> None:
    """Set two rendered reports' paired verdicts side by side: which replicate, which one report alone resolves,
    and whether they differ by more than their own sampling error.

    Reads the report folders only (their tables/*.csv), so they may come from different machines or dataset draws.
    """
    from benchmark.render.agreement import write_comparison

    text = write_comparison(report_a, report_b, out, pool)
    state().out.print(f"comparison: {out}" if out is not None else text, markup=False)


@bench_group.command("pool")
@click.argument("reports", nargs=-1, required=True, type=click.Path(path_type=Path))
@_markdown_out
def pool(reports: tuple[Path, ...], out: Path | None) -> None:
    """Pool the paired tests of two or more rendered reports of independent dataset draws (different dataset
    seeds): each comparison's pooled Δ, MDE and verdict, on the draws' test sets and over their test episodes,
    and whether the draws measure one difference (Cochran's Q).

    Reads the report folders only (their tables/*.csv and report.json); a comparison is pooled over the draws that
    tested it, at least two.
    """
    from benchmark.render.pooling import write_pooled

    text = write_pooled(list(reports), out)
    state().out.print(f"pooled: {out}" if out is not None else text, markup=False)


def _render(specs, options, out: Path) -> Path:
    from benchmark.datasets import unconfigured
    from benchmark.render.report import render_reproduction
    from benchmark.runner import git_commit

    profile = options.loaded_profile()
    skipped = {spec.name: reason for spec in specs if (reason := unconfigured(spec, profile)) is not None}
    return render_reproduction(specs, options.resolved_tracking_uri, options.profile, git_commit(), out, skipped)


@click.command("reproduce")
@click.option(
    "--only",
    multiple=True,
    help="Run only these specs: suite spec names or spec files anywhere (repeatable); default: all.",
)
@click.option(
    "--out",
    type=OutputPath("folder"),
    default=Path("reports"),
    show_default=True,
    help="Where the report is written.",
)
@run_options
def reproduce(only, out, **run_settings) -> None:
    """Regenerate every table and figure of the paper: run all specs, then render the report."""
    from benchmark.spec import load_spec, suite_specs

    suite = suite_specs()
    unknown = sorted(name for name in only if name not in suite and not Path(name).is_file())
    if unknown:
        raise ConfigError(f"unknown spec(s) {unknown}: neither a spec file nor one of the suite's specs {suite}")
    specs = [load_spec(name) for name in only or suite]
    options = _options(**run_settings)
    ok = _run(specs, options, out / "report.json")
    index = _render(specs, options, out)
    state().out.print(f"report: {index}", markup=False)
    if not ok:
        raise SystemExit(1)
