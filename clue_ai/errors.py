"""The suite's exceptions: every user-facing failure is one of these, with a message that names
the file, episode or field at fault, so the CLI can print it without a traceback."""

from __future__ import annotations

from dataclasses import dataclass


class ClueAIError(Exception):
    """Base class of every error the suite reports to a user."""


class ConfigError(ClueAIError):
    """A configuration value, parameter or command-line option is invalid."""


class SimulationError(ClueAIError):
    """The simulator could not produce an episode of the requested class from its seed."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: where it is (episode, file, field) and what it is."""

    message: str
    episode: str | None = None
    file: str | None = None
    field: str | None = None

    def __str__(self) -> str:
        where = [part for part in (self.episode, self.file) if part]
        location = "/".join(where) if where else "dataset"
        if self.field:
            location += f" [{self.field}]"
        return f"{location}: {self.message}"


class DataError(ClueAIError):
    """A dataset or episode is invalid; carries every problem found, not just the first."""

    def __init__(self, problems: list[Problem] | Problem):
        self.problems = [problems] if isinstance(problems, Problem) else list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))

    def __reduce__(self) -> tuple:
        """Pickled by its problems: one raised in a simulation worker reaches the parent as it was raised."""
        return type(self), (self.problems,)


class NotFittedError(ClueAIError):
    """A method was asked to predict, explain or save before it was fitted (or loaded)."""


class MethodContractError(ClueAIError):
    """A method broke the estimator contract (e.g. probabilities of the wrong shape or not summing to 1)."""


class MethodError(ClueAIError):
    """An exception raised inside a method's own code, located: the method and the file, line and function of
    its code where it was raised (:func:`clue_ai.methods.errors.method_errors` makes it)."""

    def __init__(self, method: str, error: BaseException, file: str, line: int | None, function: str):
        self.method, self.error, self.file, self.line, self.function = method, error, file, line, function
        super().__init__(f"method {method!r} failed at {file}:{line} (in {function}): {type(error).__name__}: {error}")

    def __reduce__(self) -> tuple:
        """Pickled by its parts, the original error as its type's name and message: a benchmark worker's error
        crosses the process pool whole even when the plugin's own exception cannot be pickled."""
        error = (type(self.error).__name__, str(self.error))
        return (_located, (self.method, error, self.file, self.line, self.function))


def _located(method: str, error: tuple[str, str], file: str, line: int | None, function: str) -> MethodError:
    """A :class:`MethodError` rebuilt from its pickled parts (the original error stands in by name and message)."""
    name, message = error
    return MethodError(method, type(name, (Exception,), {})(message), file, line, function)
