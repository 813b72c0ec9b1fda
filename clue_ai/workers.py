"""Pool workers that end with the process that started them.

A driver killed outright (kill -9, the OOM killer) cannot shut its process pool down: its workers are
handed to init and go on, finishing their queue into a dataset or a run store that the rerun is already
resuming, and then wait for work forever. Each pool (the simulator's, the benchmark's local executor)
starts its workers with :func:`die_with_parent`, so they stop within a second of their driver.
"""

from __future__ import annotations

import os
import threading
import time

PARENT_POLL_S = 1.0


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # reparented: the driver is gone, and nothing will collect what this process does next


def die_with_parent() -> None:
    """A pool initializer: watch the parent from a daemon thread and exit when it is gone. Not
    ``PR_SET_PDEATHSIG``, which fires when the *thread* that spawned the worker ends, not the process."""
    threading.Thread(target=_watch, args=(os.getppid(),), name="clue-ai-parent-watch", daemon=True).start()
