"""``clue-ai dataset``: check and describe native datasets."""

from __future__ import annotations

import json
from pathlib import Path

import click
from rich.table import Table

from clue_ai.cli.common import OutputPath, progress_bar, state
from clue_ai.data import Dataset
from clue_ai.data.native import finalise, remove_partials
from clue_ai.data.summary import summarize
from clue_ai.settings import Resources, cli_options


@click.group("dataset")
def dataset_group() -> None:
    """Check, describe and preview native datasets."""


@dataset_group.command("check")
@click.argument("path", type=click.Path(path_type=Path))
def check(path: Path) -> None:
    """Report every problem in the dataset at PATH in one pass; exit 1 if there is any."""
    dataset = Dataset.open(path, verify=False)
    _exit_on_problems(_checked(dataset), f"in {path}")
    state().out.print(f"ok: {len(dataset)} episodes, fingerprint {dataset.fingerprint}", markup=False)


def _checked(dataset: Dataset) -> list:
    """Every problem of ``dataset``'s files, with a progress bar over its episodes."""
    with progress_bar("checking episodes", len(dataset)) as advance:
        return dataset.check(progress=lambda _id: advance())


def _exit_on_problems(problems: list, where: str) -> None:
    """Print each problem and a count ``N problem(s) <where>``, then exit 1; nothing when there are none."""
    if problems:
        out = state().out
        for problem in problems:
            out.print(str(problem), markup=False)
        out.print(f"{len(problems)} problem(s) {where}", markup=False)
        raise SystemExit(1)


@dataset_group.command("finalise")
@click.argument("path", type=click.Path(path_type=Path))
def finalise_command(path: Path) -> None:
    """Accept PATH's files as they are now: check them, then record their manifest and fingerprint.

    Use it after changing a dataset on purpose (adding, removing or editing episodes) or to close an
    interrupted write you do not want to resume; leftover .partial-* folders are removed. Runs and
    cached features then use the new fingerprint. Exit 1, changing nothing, if the check finds problems.
    """
    dataset = Dataset.open(path, verify=False)
    remove_partials(dataset.root)
    problems = [p for p in _checked(dataset) if p.field != "fingerprint"]
    _exit_on_problems(problems, f"in {path}: fix them first; nothing was finalised")
    out = state().out
    old = dataset.info.fingerprint
    new = finalise(dataset.root, dataset.info)
    change = "unchanged" if new == old else f"was {old or 'not finalised'}"
    out.print(f"finalised {len(dataset)} episodes: fingerprint {new} ({change})", markup=False)


def open_finalised(path: Path) -> Dataset:
    """The dataset at PATH for describing it: a dataset whose writing did not complete is an error."""
    dataset = Dataset.open(path)
    if not dataset.finalised:
        raise dataset.unfinalised_error()
    return dataset


@dataset_group.command("info")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def info(path: Path, as_json: bool) -> None:
    """Print class counts, tasks, durations, sensor rates and the fingerprint of PATH."""
    summary = summarize(open_finalised(path))
    out = state().out
    if as_json:
        out.print(json.dumps(summary, indent=2), markup=False)
        return
    out.print(f"[bold]{summary['name']}[/bold]  ({summary['episodes']} episodes, format v{summary['format_version']})")
    out.print(f"fingerprint: {summary['fingerprint']}", markup=False)
    table = Table("class", "episodes", title="classes")
    for name, count in summary["classes"].items():
        table.add_row(name, str(count))
    out.print(table)
    tasks = Table("task", "episodes", title="tasks")
    for name, count in summary["tasks"].items():
        tasks.add_row(name, str(count))
    out.print(tasks)
    stats = Table("quantity", "min", "mean", "max", title="durations and rates")
    rows = {"duration (s)": summary["duration_s"], "detection delay (s)": summary["detection_delay_s"]}
    rows.update({f"{k.replace('_hz', '')} rate (Hz)": v for k, v in summary["sensor_rates"].items()})
    for name, value in rows.items():
        cells = [f"{value[k]:.3g}" for k in ("min", "mean", "max")] if value else ["-", "-", "-"]
        stats.add_row(name, *cells)
    out.print(stats)
    total = summary["episodes"]
    streams = [f"{k} {'absent' if n == 0 else f'in {n} of {total} episodes'}" for k, n in summary["modalities"].items()]
    out.print("streams: " + ", ".join(streams), markup=False)


@dataset_group.command("preview")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--out", "out", required=True, type=OutputPath("file", (".png",)), help="PNG file to write.")
@click.option("--episodes", "episodes", multiple=True, help="Episode ids to show (default: one per class).")
def preview(path: Path, out: Path, episodes: tuple[str, ...]) -> None:
    """Draw a contact sheet of PATH: per class one episode's frames, spectrogram and gripper curves."""
    from clue_ai.data.preview import render_preview

    written = render_preview(open_finalised(path), out, episodes or None)
    state().out.print(f"wrote {written}", markup=False)


@dataset_group.command("audit")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option("--out", "out", type=OutputPath("folder"), help="Folder for dataset-audit.json, .md and a .png figure.")
@click.option("--seeds", default=5, show_default=True, type=int, help="Stratified splits to cross-validate over.")
@click.option(
    "--threshold",
    "thresholds",
    multiple=True,
    metavar="PROBE=F1",
    help="Flag PROBE (process, task, proprio, audio, vision, depth) above this macro-F1 %; repeatable.",
)
@click.option(
    "--probe",
    "probes",
    multiple=True,
    help="Run only this probe family (process, task, proprio, audio, vision, depth).",
)
@click.option("--fail-on-flag", is_flag=True, help="Exit 1 if any probe is flagged.")
@cli_options(Resources, "cache_dir")
def audit(
    path: Path,
    as_json: bool,
    out: Path | None,
    seeds: int,
    thresholds: tuple[str, ...],
    probes: tuple[str, ...],
    fail_on_flag: bool,
    cache_dir: Path | None,
) -> None:
    """Probe PATH for shortcuts: can the recording process, the task or one stream alone name the class?

    The pretrained vision probe's ImageNet features are read from (and written to) the feature store."""
    from clue_ai.audit import FAMILIES, markdown, write
    from clue_ai.audit import audit as run_audit
    from clue_ai.errors import ConfigError
    from clue_ai.features.store import open_store

    limits = {}
    for item in thresholds:
        probe, _, value = item.partition("=")
        try:
            limits[probe.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--threshold {item!r}: expected PROBE=F1, e.g. process=30") from None
    dataset = Dataset.open(path)
    with progress_bar("reading episodes", len(dataset)) as advance:
        store = open_store(cache_dir=cache_dir)
        families = probes or FAMILIES
        report = run_audit(dataset, seeds=seeds, thresholds=limits, families=families, progress=advance, store=store)
    console = state().out
    if out is not None:
        for written in write(report, out):
            state().err.print(f"wrote {written}", markup=False)
    if as_json:
        console.print(json.dumps(report.to_dict(), indent=2), markup=False)
    else:
        console.print(markdown(report), markup=False)
    if fail_on_flag and report.flagged:
        raise SystemExit(1)
