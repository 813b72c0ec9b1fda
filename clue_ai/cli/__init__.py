"""The ``clue-ai`` command line. Each command group lives in its own module and is added here."""

from __future__ import annotations

import click

from clue_ai import __version__
from clue_ai.cli.bench import bench_group, reproduce
from clue_ai.cli.cache import cache_group
from clue_ai.cli.common import CliState, ClueAIGroup, configure_logging
from clue_ai.cli.dataset import dataset_group
from clue_ai.cli.doctor import doctor_command
from clue_ai.cli.imports import import_group
from clue_ai.cli.methods import methods_group
from clue_ai.cli.model import evaluate_command, identify_command, train_command
from clue_ai.cli.simulate import simulate
from clue_ai.cli.tune import tune_command


@click.group(cls=ClueAIGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="clue-ai")
@click.option("-q", "--quiet", is_flag=True, help="Hide progress bars and informational messages.")
@click.option("--debug", is_flag=True, help="Print the full traceback behind an error's one-line message.")
@click.pass_context
def main(ctx: click.Context, quiet: bool, debug: bool) -> None:
    """clue-ai: multimodal anomaly identification benchmark for robot manipulation."""
    ctx.obj = CliState(quiet=quiet, debug=debug)
    configure_logging(quiet)


main.add_command(dataset_group)
main.add_command(import_group)
main.add_command(methods_group)
main.add_command(bench_group)
main.add_command(reproduce)
main.add_command(train_command)
main.add_command(evaluate_command)
main.add_command(identify_command)
main.add_command(simulate)
main.add_command(tune_command)
main.add_command(doctor_command)
main.add_command(cache_group)
