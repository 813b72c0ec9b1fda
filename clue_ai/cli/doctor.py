"""``clue-ai doctor``: what the suite sees on this machine (versions, device, weights, stores, methods, servers)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource
from rich.table import Table
from rich.text import Text

from clue_ai.cli.common import state


def _size(location: dict[str, Any]) -> str:
    if not location.get("exists"):
        return "absent"
    size, unit = float(location["bytes"]), 0
    while size >= 1024 and unit < 4:
        size, unit = size / 1024, unit + 1
    return f"{size:.1f} {('B', 'KiB', 'MiB', 'GiB', 'TiB')[unit]}, {location['files']} files"


def _table(title: str, *columns: str) -> Table:
    """A table whose cells wrap rather than cut paths short."""
    table = Table(title=title)
    for column in columns:
        table.add_column(column, overflow="fold")
    return table


def _add(table: Table, *cells: str | Text) -> None:
    """A row of plain text: paths and messages may hold ``[...]``, which rich would take for markup."""
    table.add_row(*(cell if isinstance(cell, Text) else Text(cell) for cell in cells))


def _print(report: dict[str, Any], found: list[str]) -> None:
    out = state().out
    versions = _table("versions", "package", "version")
    for name, version in report["versions"].items():
        _add(versions, name, version or Text("not installed", style="red"))
    out.print(versions)

    device = report["device"]
    where = device.get("gpu") or f"{device['cpu']} ({device['cpu_count']} cores, {device['torch_threads']} threads)"
    out.print(
        Text.assemble(("device ", "bold"), f"{device['device']}: {where}; precision ", (device["precision"], "bold")),
        Text(f"({device['precision_reason']}); torch CUDA build: {device['torch_cuda_build'] or 'none (CPU wheel)'}"),
    )
    out.print(Text.assemble(("backbone trunks ", "bold"), (device["trunk"], "bold"), f" ({device['trunk_reason']})"))

    weights = _table("backbone weights", "backbone", "weights", "where")
    for row in report["backbones"]:
        if row["weights"] == "found":
            hashed = "" if row.get("matches_torchvision_hash", True) else " (hash differs from torchvision's)"
            cells = (Text("ImageNet", style="green"), f"{row['path']} [{row['source']}]{hashed}")
        elif row["weights"] == "random":
            cells = (Text("random", style="yellow"), f"not found (looked for {' and '.join(row['looked_for'])})")
        else:
            cells = (Text("error", style="bold red"), row["error"])
        _add(weights, row["backbone"], *cells)
    out.print(weights)

    places = _table("locations", "location", "path", "size")
    loc = report["locations"]
    store = loc["feature_store"]
    _add(places, f"feature store ({store['source']})", store["path"], _size(store))
    tracking = loc["tracking"]
    _add(places, f"MLflow ({tracking['kind']})", tracking["uri"], _size(tracking) if "exists" in tracking else "")
    if "artifacts" in tracking:
        _add(places, "MLflow artifacts", tracking["artifacts"]["path"], _size(tracking["artifacts"]))
    datasets = ", ".join(loc["data"]["datasets"]) or "no datasets"
    _add(places, "data", loc["data"]["path"], f"{_size(loc['data'])}; {datasets}")
    out.print(places)

    methods = _table("registered methods", "method", "entry point", "package", "status")
    for row in report["methods"]:
        status = Text("loads", style="green") if row["loads"] else Text(row["error"], style="bold red")
        _add(methods, row["name"], row["entry_point"], f"{row['distribution']} {row['version']}", status)
    out.print(methods)

    for name, check in report["services"].items():
        label = name.replace("_", " ")
        if check is None:
            out.print(Text(f"{label}: not configured"))
        else:
            style = "green" if check["reachable"] else "bold red"
            target = check.get("url") or check["address"]
            out.print(Text.assemble(f"{label} {target}: ", (check["detail"], style)))

    for line in found:
        out.print(Text(f"problem: {line}", style="bold red"))
    if not found:
        out.print(Text("no problems found", style="green"))


@click.command("doctor")
@click.option(
    "--weights-dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Also look for torchvision checkpoints here, under torchvision's file names (e.g. vgg16-397923af.pth).",
)
@click.option(
    "--cache-dir", "features_dir", type=click.Path(path_type=Path), default=None, help="Feature store to report."
)
@click.option("--data-dir", type=click.Path(path_type=Path), default=Path("data"), show_default=True)
@click.option(
    "--tracking-uri",
    envvar="MLFLOW_TRACKING_URI",
    default=None,
    help="MLflow tracking URI to report and, for http(s), to reach (default: $MLFLOW_TRACKING_URI, else ./mlflow.db).",
)
@click.option(
    "--scheduler",
    envvar="DASK_SCHEDULER_ADDRESS",
    default=None,
    help="Dask scheduler tcp://HOST:PORT to reach (default: $DASK_SCHEDULER_ADDRESS).",
)
@click.option(
    "--timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=2.0,
    show_default=True,
    help="Seconds to wait for each server.",
)
@click.option("--require-imagenet", is_flag=True, help="Exit 1 unless every backbone has ImageNet weights.")
@click.option("--require-gpu", is_flag=True, help="Exit 1 unless torch sees a CUDA GPU.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.pass_context
def doctor_command(
    ctx: click.Context,
    weights_dir: Path | None,
    features_dir: Path | None,
    data_dir: Path,
    tracking_uri: str | None,
    scheduler: str | None,
    timeout: float,
    require_imagenet: bool,
    require_gpu: bool,
    as_json: bool,
) -> None:
    """Report what the suite sees here: versions, device and precision, backbone weights, the feature store,
    MLflow store and data folders with their sizes, registered methods, and configured servers.

    Exit code 1 when something is broken (a bad checkpoint, a method that does not load, an unreachable
    configured server) or missing of what was required (--require-imagenet, --require-gpu).
    """
    from clue_ai.doctor import collect, problems

    if ctx.get_parameter_source("tracking_uri") is ParameterSource.ENVIRONMENT:
        state().err.print("tracking URI from $MLFLOW_TRACKING_URI (bench/tune use it only with --tracking-uri)")
    report = collect(weights_dir, features_dir, data_dir, tracking_uri, scheduler, timeout)
    found = problems(report, require_imagenet=require_imagenet, require_gpu=require_gpu)
    if as_json:
        state().out.print(json.dumps({**report, "problems": found}, indent=2), markup=False)
    else:
        _print(report, found)
    if found:
        ctx.exit(1)
