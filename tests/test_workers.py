"""A pool worker ends with its driver, even one killed outright (:mod:`clue_ai.workers`)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

DRIVER = """
import multiprocessing, sys, time
from concurrent.futures import ProcessPoolExecutor
from clue_ai.workers import die_with_parent
from tests.test_workers import sleep_and_tell

if __name__ == "__main__":
    context = multiprocessing.get_context("spawn")
    initializer = die_with_parent if sys.argv[2] == "watched" else None
    with ProcessPoolExecutor(1, mp_context=context, initializer=initializer) as pool:
        pool.submit(sleep_and_tell, sys.argv[1]).result()
"""


def sleep_and_tell(path: str) -> None:
    Path(path).write_text(str(os.getpid()))
    time.sleep(60)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()


def worker_after_driver_killed(tmp_path: Path, mode: str) -> bool:
    """Whether the worker of a driver killed with SIGKILL is still alive 5 s later (and kill it if so)."""
    told = tmp_path / f"{mode}.pid"
    repo = Path(__file__).resolve().parents[1]
    driver = subprocess.Popen([sys.executable, "-c", DRIVER, str(told), mode], cwd=repo)
    deadline = time.monotonic() + 60
    while not told.exists() or not told.read_text():
        assert time.monotonic() < deadline and driver.poll() is None, "the worker never started"
        time.sleep(0.1)
    worker = int(told.read_text())
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    time.sleep(5)
    survived = alive(worker)
    if survived:
        os.kill(worker, signal.SIGKILL)
    return survived


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_a_worker_does_not_outlive_a_driver_killed_outright(tmp_path):
    assert not worker_after_driver_killed(tmp_path, "watched")
    assert worker_after_driver_killed(tmp_path, "unwatched")  # what the watch is for: without it, it lives on
