"""Shared CLI plumbing: the ``--quiet`` and ``--debug`` flags, rich consoles and progress bars, error reporting."""

from __future__ import annotations

import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import click
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from clue_ai.errors import ClueAIError, MethodError
from clue_ai.owned import file_in_the_way


@dataclass
class CliState:
    quiet: bool = False
    debug: bool = False  # print the traceback behind an error's one line

    @property
    def out(self) -> Console:
        """Results: stdout."""
        return Console(highlight=False, soft_wrap=True)

    @property
    def err(self) -> Console:
        """Progress and diagnostics: stderr, silenced by ``--quiet``."""
        return Console(stderr=True, highlight=False, quiet=self.quiet)


QUIET_LIBRARIES = (
    "mlflow",
    "alembic",
    "hmmlearn",
    "optuna",
    "distributed",
    "urllib3",
    "numba",
    "torch._dynamo",
    "torch._inductor",
    "torch.utils.cpp_extension",
)
"""Third-party loggers whose INFO and warnings (MLflow's table creation, hmmlearn's "Model is not converging",
inductor's "No CUDA runtime is found" while compiling a CPU trunk) say nothing a user can act on: only their
errors reach the console."""


def configure_logging(quiet: bool) -> None:
    """One format for every message on stderr: the suite's warnings (each once), errors; ``--quiet`` keeps errors.

    The logging module (the suite's ``clue_ai.*`` loggers, third-party ones) prints ``LEVEL: message``;
    rich progress bars share the same stream.
    """
    import logging
    import os

    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # read when mlflow is imported, here and in workers
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.ERROR if quiet else logging.WARNING)
    for name in QUIET_LIBRARIES:
        logging.getLogger(name).setLevel(logging.ERROR)


def state() -> CliState:
    ctx = click.get_current_context()
    return ctx.find_object(CliState) or CliState()


@contextmanager
def progress_bar(description: str, total: int | None) -> Iterator[Ticker]:
    """A rich progress bar on stderr (hidden with ``--quiet``); yields a :class:`Ticker` (``advance(n=1)``)."""
    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        CountColumn(),
        TimeElapsedColumn(),
        RemainingColumn(),
    ]
    with Progress(*columns, console=state().err, transient=False) as bar:
        yield Ticker(bar, bar.add_task(description, total=total))


LOG_LINES = 20
"""Without a terminal (output to a file, CI) a progress bar prints a plain line about every 1/20th of its work."""


def _count(task: Task) -> str:
    """``done/total`` of a task: of its items when it counts them apart from its work, else of its work."""
    done, total = task.fields.get("items", (task.completed, task.total))
    return f"{int(done)}/{int(total)}" if total is not None else f"{int(done)}/?"


def eta_seconds(task: Task) -> float | None:
    """The work left at the average rate since the work started (None before any of it is timed).

    Not rich's windowed rate: a reproduction's runs finish seconds or minutes apart, and a rate over the last
    30 s swings between them (:meth:`Ticker.start` says what is timed)."""
    timed = task.completed - task.fields.get("resumed", 0.0)
    if not task.total or not task.elapsed or timed <= 0:
        return None
    return task.elapsed / timed * max(task.total - task.completed, 0.0)


class RemainingColumn(TimeRemainingColumn):
    """Rich's time-remaining column, from :func:`eta_seconds`."""

    def render(self, task: Task) -> Text:
        eta = 0.0 if task.finished else eta_seconds(task)
        if eta is None:
            return Text("-:--:--", style="progress.remaining")
        minutes, seconds = divmod(int(eta), 60)
        hours, minutes = divmod(minutes, 60)
        return Text(f"{hours}:{minutes:02d}:{seconds:02d}", style="progress.remaining")


class CountColumn(MofNCompleteColumn):
    """Rich's done/total column, counting a task's items when they are of unequal size (:meth:`Ticker.start`)."""

    def render(self, task: Task) -> Text:
        if "items" not in task.fields:
            return super().render(task)
        return Text(_count(task), style="progress.download")


@dataclass
class Ticker:
    """Advances one progress-bar task; :meth:`start` for work whose size is known only later.

    A live bar needs a terminal: when stderr is a file, every ~5 % of the work (and the end) prints
    one line ``description: done/total, elapsed, ETA`` instead, so a long reproduction shows where it is.
    """

    bar: Progress
    task: TaskID
    _logged: float = 0

    def __call__(self, n: float = 1, total: float | None = None) -> None:
        """``n`` more of the work done (with a ``count``: one more item, of cost ``n``); ``total``: the work's
        size re-estimated (a reproduction learns its runs' costs as they finish)."""
        self.update(self.bar.tasks[self.task].completed + n, total, item=True)

    def update(self, done: float, total: float | None, item: bool = False) -> None:
        """The work done and its size (None: as it was), both re-estimated (a reproduction's runs in flight count
        their seconds so far); ``item``: one more item finished with it."""
        fields = self.bar.tasks[self.task].fields
        if item and "items" in fields:
            finished, count = fields["items"]
            self.bar.update(self.task, items=(finished + 1, count))
        self.bar.update(self.task, completed=done, **({} if total is None else {"total": total}))
        if not self.bar.console.is_terminal and not self.bar.console.quiet:
            self._log_line()

    def start(self, total: float, done: float = 0, count: int | None = None) -> None:
        """The work's size is known and it begins now, ``done`` of it already there (a resumed simulation).

        The clock restarts, so elapsed time and ETA measure this work, not what came before it
        (planning, simulating a dataset), and what is already done is not timed. ``count``: the work is that
        many items of unequal cost (runs), ``total`` their summed cost; the bar then shows items done of
        ``count``, its ETA the cost left at the rate so far, and each call is one item of the cost it is given."""
        fields = {"resumed": done} if count is None else {"items": (0, count), "resumed": done}
        self.bar.reset(self.task, total=total, completed=done, visible=True, **fields)
        self._logged = done

    def sibling(self, description: str) -> Ticker:
        """Another task on the same bar, hidden until it is :meth:`start`-ed."""
        return Ticker(self.bar, self.bar.add_task(description, total=None, visible=False))

    def _log_line(self) -> None:
        task = self.bar.tasks[self.task]
        if not task.total:
            return
        step = max(1.0, task.total / LOG_LINES)
        if task.completed < task.total and task.completed - self._logged < step:
            return
        self._logged = task.completed
        elapsed = task.elapsed or 0.0
        eta = eta_seconds(task)
        self.bar.console.print(
            f"{task.description}: {_count(task)}, {elapsed / 60:.1f} min elapsed, "
            + ("ETA unknown" if eta is None else f"ETA {eta / 60:.1f} min"),
            markup=False,
            highlight=False,
        )


class OutputPath(click.Path):
    """A path the command will write, checked when the command line is parsed, before any work: a file that
    would be a folder, a folder that would be a file, a file in the way of its folders or the wrong suffix is a
    usage error naming the option, not a traceback after the work is done (and its result lost)."""

    def __init__(self, kind: str, suffixes: tuple[str, ...] = ()):
        super().__init__(file_okay=kind == "file", dir_okay=kind == "folder", path_type=Path)
        self.kind, self.suffixes = kind, suffixes

    def convert(self, value, param, ctx) -> Path:
        path = super().convert(value, param, ctx)
        if self.suffixes and path.suffix.lower() not in self.suffixes:
            self.fail(f"{path} must end in {' or '.join(self.suffixes)}", param, ctx)
        if (blocking := file_in_the_way(path)) is not None:
            self.fail(f"{path}: {blocking} is a file, so no {self.kind} can be written below it", param, ctx)
        return path


class ClueAIGroup(click.Group):
    """A click group that turns the suite's errors into a one-paragraph message and exit code 1.

    An error from inside a method's code (:class:`~clue_ai.methods.errors.MethodError`) is one line naming the
    method and the file and line of its code; ``--debug`` prints the traceback above any error's line.
    """

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except ClueAIError as error:
            debug = isinstance(ctx.obj, CliState) and ctx.obj.debug
            if debug:
                traceback.print_exception(error)
                sys.stderr.flush()
            hint = " (--debug prints the traceback)" if isinstance(error, MethodError) and not debug else ""
            click.echo(f"error: {error}{hint}", err=True)
            ctx.exit(1)
