"""Settings a C library reads once, when a process starts: put them where the processes it starts see them.

glibc's allocator (``benchmark.memory``) and numpy's, OpenBLAS's and OpenCV's kernel choice
(``clue_ai.sim.cpu_dispatch``) are fixed when the library loads, so setting them in a running process changes
nothing for it; they reach a pool's workers through the environment those are spawned with.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping


@contextlib.contextmanager
def for_new_processes(env: Mapping[str, str]) -> Iterator[None]:
    """``env`` in this process's environment while the block runs, for the processes it starts; a value the user
    set wins, and the environment is as before afterwards (the process's other children keep theirs)."""
    added = {name: value for name, value in env.items() if name not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


def started_with(env: Mapping[str, str]) -> bool:
    """Whether this process was started with every setting of ``env`` (its environment at start, Linux's
    ``/proc/self/environ``, not ``os.environ`` as changed since); False where that cannot be read."""
    try:
        with open("/proc/self/environ", "rb") as environ:
            entries = environ.read().split(b"\0")
    except OSError:
        return False
    at_start = dict(entry.decode(errors="replace").partition("=")[::2] for entry in entries if entry)
    return all(at_start.get(name) == value for name, value in env.items())
