"""The C allocator runs execute with, and handing a worker's freed heap back after a run that left it large.

Runs execute with glibc's mmap off (:data:`ALLOCATOR_ENV`): large allocations come from the heap and
stay there when freed, which makes a flattened-feature row's epoch 1.6× faster than fresh,
page-faulting mmaps (docs/model.md). glibc reads the settings when a process starts, so a local pool
puts them in the environment of the workers it spawns (:func:`allocator_for_new_processes`), and ``nox -s
demo``/``reproduce`` set them for the driving process, where ``--workers 1`` runs execute.

The price is that a process keeps the largest heap any of its runs needed, and more through
fragmentation: a pool worker of the standard reproduction that had run several ResNet w/o AP rows
reached 11 GB, and two of them beside the test suite overran a 24 GB machine. So after each run a
process whose resident memory exceeds :data:`RELEASE_ABOVE` gives its free heap back (glibc's
``malloc_trim``); the next run faults in only what it uses again. An ordinary run stays below the
line and pays nothing. Elsewhere than glibc this does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc
import os
from collections.abc import Callable

from clue_ai.environment import for_new_processes

ALLOCATOR_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(16 << 30)}
"""No mmap for large allocations, and no giving the heap back when it is freed (noxfile.py sets the same)."""
RELEASE_ABOVE = 4 << 30
"""Resident bytes after a run above which the freed heap is handed back (ordinary runs stay at 1–3 GB)."""


def allocator_for_new_processes() -> contextlib.AbstractContextManager[None]:
    """:data:`ALLOCATOR_ENV` in this process's environment while the block runs, for the processes it starts (this
    one's allocator is fixed already); a value the user set wins, and the environment is as before afterwards."""
    return for_new_processes(ALLOCATOR_ENV)


def resident_bytes() -> int | None:
    """This process's resident memory (Linux's ``/proc/self/statm``), or None where that cannot be read."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None in another C library."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_heap(above: int = RELEASE_ABOVE) -> bool:
    """Give the heap's free memory back to the system if this process holds more than ``above`` bytes;
    whether it did."""
    resident, trim = resident_bytes(), _malloc_trim()
    if resident is None or trim is None or resident <= above:
        return False
    gc.collect()  # what only a reference cycle still holds is freed first
    trim(0)
    return True
