"""``clue-ai tune``: Optuna hyperparameter search scored by cross-validation inside the training split."""

from __future__ import annotations

import json

import click

from benchmark.settings import TuneSettings
from clue_ai.cli.common import OutputPath, state
from clue_ai.cli.model import parse_settings
from clue_ai.settings import cli_options, from_cli


@click.command("tune")
@cli_options(TuneSettings)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Fixed parameter (not tuned).")
@click.option(
    "--export", type=OutputPath("file", (".yaml", ".yml")), default=None, help="Write the best parameters to YAML."
)
def tune_command(overrides, export, **values) -> None:
    """Tune METHOD's search space on DATASET; each trial is an MLflow run nested under the study run."""
    from benchmark.runner import git_commit
    from benchmark.tuning import describe, export_best, tune

    params, preprocess = parse_settings(None, overrides)
    settings = from_cli(TuneSettings, values, overrides=params, preprocess=preprocess)
    result = tune(settings, tags={"git_commit": git_commit()})
    summary = describe(result)
    if export is not None:
        summary["exported"] = str(export)
        export_best(result, params, export, preprocess)
    state().out.print(json.dumps(summary, indent=2, default=str), markup=False)
