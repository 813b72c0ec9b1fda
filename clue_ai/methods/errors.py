"""Exceptions raised inside a method's own code, turned into one line that says where.

A typo in a plugin (``self.params.temprature``) should read as *which method, which file and line*,
not as a traceback through the suite's pipeline. :func:`method_errors` wraps the calls into a method
(``fit``, ``predict_proba``, ``explain``); an exception whose traceback passes through the method's
own modules becomes a :class:`~clue_ai.errors.MethodError` located at the innermost frame there. The suite's own
errors (``ConfigError``, ``DataError``...) already say what is wrong and pass through unchanged, as
does any exception raised outside the method's code.
"""

from __future__ import annotations

import inspect
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from clue_ai.errors import ClueAIError, MethodError


def method_files(method: Any) -> set[Path]:
    """The source files of ``method``'s class and its bases, the suite's ``Method`` template excepted."""
    from clue_ai.methods.base import Method

    cls = method if isinstance(method, type) else type(method)
    files = set()
    for base in cls.__mro__:
        if base in (Method, object) or base.__module__ in ("abc", "builtins"):
            continue
        try:
            files.add(Path(inspect.getfile(base)).resolve())
        except TypeError:  # a class defined without a source file
            continue
    return files


def method_error(method: Any, error: BaseException) -> MethodError | None:
    """``error`` located at the innermost frame of its traceback in ``method``'s code; None when it never got there."""
    files = method_files(method)
    frames = [f for f in traceback.extract_tb(error.__traceback__) if Path(f.filename).resolve() in files]
    if not frames:
        return None
    frame = frames[-1]
    return MethodError(getattr(method, "name", type(method).__name__), error, frame.filename, frame.lineno, frame.name)


@contextmanager
def method_errors(method: Any, keep: tuple[type[BaseException], ...] = ()) -> Iterator[None]:
    """Re-raise an exception from ``method``'s code as a :class:`~clue_ai.errors.MethodError` (chained to it).

    ``keep``: exception types that must pass through as they are (a tuner's prune exception, which a
    method raises through ``ctx.report`` on purpose).
    """
    try:
        yield
    except (ClueAIError, *keep):
        raise
    except Exception as error:
        located = method_error(method, error)
        if located is None:
            raise
        raise located from error
