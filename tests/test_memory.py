"""A worker hands a large run's freed heap back (benchmark.memory), as reproduce's allocator settings keep it."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from benchmark.executors import LocalProcessPool
from benchmark.memory import ALLOCATOR_ENV, _malloc_trim, release_freed_heap, resident_bytes

FREED_HEAP = """
import numpy as np
from benchmark.memory import release_freed_heap, resident_bytes
array = np.ones(300 << 20, dtype=np.uint8)  # 300 MB from the heap (mmap off), touched
del array
held = resident_bytes()
print(held, release_freed_heap(above=held + (1 << 30)), resident_bytes(), release_freed_heap(above=0), resident_bytes())
"""


def test_resident_bytes_reads_this_process():
    resident = resident_bytes()
    assert resident is not None and 10 << 20 < resident < 64 << 30


@pytest.mark.skipif(_malloc_trim() is None, reason="not glibc: there is no malloc_trim to call")
def test_a_process_above_the_line_gives_its_freed_heap_back_and_one_below_keeps_it():
    out = subprocess.run(
        [sys.executable, "-c", FREED_HEAP],
        env={**os.environ, **ALLOCATOR_ENV},
        capture_output=True,
        text=True,
        check=True,
    )
    held, below_released, after_below, above_released, after_above = out.stdout.split()
    assert below_released == "False" and int(after_below) > int(held) - (50 << 20)  # kept: under the line
    assert above_released == "True" and int(after_above) < int(held) - (250 << 20)  # the 300 MB went back


def test_below_the_line_nothing_is_released():
    assert release_freed_heap(above=1 << 50) is False


def _allocator_settings() -> dict[str, str | None]:
    return {name: os.environ.get(name) for name in ALLOCATOR_ENV}


def test_a_local_pool_starts_its_workers_with_the_run_allocator_unless_the_user_set_one(monkeypatch):
    user, unset = list(ALLOCATOR_ENV)
    monkeypatch.setenv(user, "65536")
    monkeypatch.setenv(unset, "")
    monkeypatch.delenv(unset)  # recorded, so the teardown restores the variable as it was
    pool = LocalProcessPool(1)
    try:
        seen = pool.submit(_allocator_settings).result(timeout=300)
    finally:
        pool.close()
    assert seen == {user: "65536", unset: ALLOCATOR_ENV[unset]}
    assert unset not in os.environ  # only the workers got it: this process's later children do not
