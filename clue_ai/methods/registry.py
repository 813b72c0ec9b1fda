"""Finding methods by name through the ``clue_ai.methods`` entry-point group.

The suite's own CLUE-AI and the baselines register there exactly as an outside package would
(``[project.entry-points."clue_ai.methods"]`` in its ``pyproject.toml``), so adding a method never
means editing this package.

A bad plugin disables its own name only. Two packages registering one name with different targets
make that name unusable (a warning names both packages, once per process) while every other method
keeps working; a plugin that fails to import fails when its name is asked for, with its error.
:func:`registrations` is the one enumeration of the group, for the registry, ``clue-ai methods`` and
``clue-ai doctor`` alike.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from clue_ai.errors import ConfigError
from clue_ai.methods.base import Method

GROUP = "clue_ai.methods"
log = logging.getLogger("clue_ai.methods")
_warned: set[str] = set()


@dataclass(frozen=True)
class Registration:
    """One entry point of the group: the name, its ``module:Class`` target, the distribution that declares it,
    and why the name is disabled (None when it is not)."""

    entry_point: EntryPoint
    distribution: str | None
    version: str | None
    error: str | None = None

    @property
    def name(self) -> str:
        return self.entry_point.name

    @property
    def value(self) -> str:
        return self.entry_point.value

    @property
    def package(self) -> str:
        return f"{self.distribution} {self.version}" if self.distribution else "an unknown package"

    def load(self) -> type[Method]:
        """The method class, checked; a ConfigError naming the entry point otherwise."""
        if self.error:
            raise ConfigError(self.error)
        try:
            cls = self.entry_point.load()
        except Exception as error:  # a broken plugin must not hide behind an import traceback
            raise ConfigError(f"method {self.name!r} ({self.value}) failed to load: {error}") from error
        if not (isinstance(cls, type) and issubclass(cls, Method)):
            raise ConfigError(f"method {self.name!r} ({self.value}) is not a clue_ai.methods.Method subclass")
        if getattr(cls, "name", None) != self.name:
            raise ConfigError(f"method {self.value} is registered as {self.name!r} but its name is {cls.name!r}")
        return cls


def registrations() -> list[Registration]:
    """Every entry point of the group, sorted by name; one seen twice (the same target) counts once.

    A name registered with different targets is disabled on every one of its entries.
    """
    unique = {(ep.name, ep.value): ep for ep in entry_points(group=GROUP)}.values()
    found = [_registration(ep) for ep in sorted(unique, key=lambda ep: (ep.name, ep.value))]
    out = []
    for entry in found:
        twins = [other for other in found if other.name == entry.name]
        if len(twins) > 1:
            entry = Registration(entry.entry_point, entry.distribution, entry.version, _collision(twins))
        out.append(entry)
    return out


def _registration(ep: EntryPoint) -> Registration:
    dist = ep.dist
    return Registration(ep, dist.metadata["Name"] if dist else None, dist.version if dist else None)


def _collision(twins: list[Registration]) -> str:
    """The error of a name several packages register (warned once per process)."""
    targets = " and ".join(f"{t.package} ({t.value})" for t in twins)
    message = f"method name {twins[0].name!r} is registered by {targets}; it is disabled until one is uninstalled"
    if twins[0].name not in _warned:
        _warned.add(twins[0].name)
        log.warning(message)
    return message


def available_methods() -> list[str]:
    """Registered method names, sorted (names disabled by a collision left out)."""
    return sorted({entry.name for entry in registrations() if entry.error is None})


def get_method(name: str) -> type[Method]:
    """The method class registered under ``name``; a clear error lists the valid names."""
    entries = [entry for entry in registrations() if entry.name == name]
    if not entries:
        raise ConfigError(f"unknown method {name!r}; registered methods: {', '.join(available_methods()) or 'none'}")
    return entries[0].load()


def make_method(name: str, params: Mapping[str, Any] | None = None) -> Method:
    """An instance of the method ``name`` with validated ``params``."""
    return get_method(name)(params)
