"""Finding methods by name through the ``clue_ai.methods`` entry-point group.

The suite's own CLUE-AI and the baselines register there exactly as an outside package would
(``[project.entry-points."clue_ai.methods"]`` in its ``pyproject.toml``), so adding a method never
means editing this package.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from clue_ai.errors import ConfigError
from clue_ai.methods.base import Method

GROUP = "clue_ai.methods"


def _entry_points() -> dict[str, EntryPoint]:
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=GROUP):
        if ep.name in found and found[ep.name].value != ep.value:
            raise ConfigError(f"method name {ep.name!r} is registered twice: {found[ep.name].value} and {ep.value}")
        found[ep.name] = ep
    return found


def available_methods() -> list[str]:
    """Registered method names, sorted."""
    return sorted(_entry_points())


def get_method(name: str) -> type[Method]:
    """The method class registered under ``name``; a clear error lists the valid names."""
    eps = _entry_points()
    if name not in eps:
        raise ConfigError(f"unknown method {name!r}; registered methods: {', '.join(sorted(eps)) or 'none'}")
    try:
        cls = eps[name].load()
    except Exception as error:  # a broken plugin must not hide behind an import traceback
        raise ConfigError(f"method {name!r} ({eps[name].value}) failed to load: {error}") from error
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise ConfigError(f"method {name!r} ({eps[name].value}) is not a clue_ai.methods.Method subclass")
    if getattr(cls, "name", None) != name:
        raise ConfigError(f"method {eps[name].value} is registered as {name!r} but its name is {cls.name!r}")
    return cls


def make_method(name: str, params: Mapping[str, Any] | None = None) -> Method:
    """An instance of the method ``name`` with validated ``params``."""
    return get_method(name)(params)
