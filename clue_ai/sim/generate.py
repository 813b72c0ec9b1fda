"""Generating a whole simulated dataset: episode plan, per-episode seeds, parallel workers, resume.

Each episode's seed is derived from (dataset seed, episode index) alone, so the data do not depend on
the number of workers or the order in which episodes finish; episodes are simulated with the numerical
libraries' kernels capped at x86-64-v3 (:mod:`clue_ai.sim.cpu_dispatch`), so they do not depend on the CPU
kind either. Episode ids are a seeded shuffle of the
indices, so an id says nothing about the class.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from clue_ai import __version__
from clue_ai.data import DatasetWriter
from clue_ai.data.native import DATASET_FILE
from clue_ai.environment import for_new_processes, started_with
from clue_ai.errors import ConfigError, SimulationError
from clue_ai.sim.cpu_dispatch import capped_dispatch_env
from clue_ai.sim.scenarios import CLASSES, TASKS
from clue_ai.sim.simulate_one import SimConfig, simulate_episode
from clue_ai.workers import die_with_parent

PAPER_COUNTS: dict[str, int] = {"SAFE": 68, "LOC": 22, "DIS": 41, "EUA": 33, "OTA": 18, "SPC": 43, "FCA": 24}
"""The paper's 249 Baxter episodes per class."""
TASK_TABLE: dict[str, dict[str, int]] = {
    "SAFE": {"put-in": 25, "push": 19, "pour": 10, "stack": 8, "pick-place": 6},
    "LOC": {"push": 8, "stack": 5, "pick-place": 5, "put-in": 4},
    "DIS": {"stack": 16, "push": 10, "put-in": 10, "pick-place": 5},
    "EUA": {"stack": 33},
    "OTA": {"push": 18},
    "SPC": {"pour": 43},
    "FCA": {"put-in": 24},
}
"""Episodes per (class, task) at the paper's counts. EUA, OTA, SPC and FCA keep the paper's one task each;
SAFE, LOC and DIS are spread so that no task's majority class is a safe guess: the task alone gives the
class in about half the episodes and a macro-F1 near 30 (docs/simulator.md). Other counts are apportioned
in the same proportions (Sainte-Laguë), so small datasets hold every task of a class that has more than
one as early as possible."""
GENERATOR = "clue_ai.sim"
FRAME_CODEC, JPEG_QUALITY, AUDIO_SUBTYPE = "jpg", 90, "PCM_16"


@dataclass(frozen=True)
class Job:
    """One planned episode."""

    id: str
    label: str
    task: str
    seed: int


def parse_counts(text: str) -> dict[str, int]:
    """``paper`` → the paper's counts; ``N`` → N episodes of every class."""
    if text.strip().lower() == "paper":
        return dict(PAPER_COUNTS)
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(f"--counts must be 'paper' or a positive integer, got {text!r}") from None
    if n < 1:
        raise ConfigError(f"--counts must be at least 1 episode per class, got {n}")
    return {label: n for label in CLASSES}


def check_counts(counts: Mapping[str, int]) -> dict[str, int]:
    unknown = sorted(set(counts) - set(CLASSES))
    if unknown:
        raise ConfigError(f"unknown classes {unknown} in counts; the classes are {CLASSES}")
    bad = {k: v for k, v in counts.items() if not isinstance(v, (int, np.integer)) or v < 0}
    if bad:
        raise ConfigError(f"episode counts must be non-negative integers, got {bad}")
    if sum(counts.values()) == 0:
        raise ConfigError("counts ask for no episodes at all")
    return {label: int(counts.get(label, 0)) for label in CLASSES}


def task_sequence(label: str, n: int) -> list[str]:
    """The tasks of a class's first ``n`` episodes: Sainte-Laguë apportionment of :data:`TASK_TABLE`'s row
    (exactly the table at the paper's counts), each next episode going to the task furthest below its share."""
    weights = TASK_TABLE[label]
    given = dict.fromkeys(weights, 0)
    order = []
    for _ in range(n):
        task = max(weights, key=lambda t: (weights[t] / (2 * given[t] + 1), -TASKS[label].index(t)))
        given[task] += 1
        order.append(task)
    return order


def plan(counts: Mapping[str, int], seed: int) -> list[Job]:
    """Every episode of the dataset: class, task (apportioned by :func:`task_sequence`), seed, id."""
    entries = [(label, task) for label in CLASSES for task in task_sequence(label, counts.get(label, 0))]
    ids = np.random.default_rng(np.random.SeedSequence([seed, 0x1D])).permutation(len(entries))
    jobs = []
    for index, (label, task) in enumerate(entries):
        episode_seed = int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])
        jobs.append(Job(f"ep{ids[index]:04d}", label, task, episode_seed))
    return jobs


def _simulate_and_write(job: Job, config: SimConfig, writer: DatasetWriter) -> str:
    episode = simulate_episode(job.label, job.seed, job.id, job.task, config)
    writer.write(episode)
    return job.id


def _provenance(counts: dict[str, int], seed: int, config: SimConfig) -> dict[str, Any]:
    return {
        "generator": GENERATOR,
        "version": __version__,
        "seed": int(seed),
        "counts": counts,
        "config": asdict(config),
        "physics": "pybullet DIRECT, TinyRenderer",
    }


def _sensors(config: SimConfig) -> dict[str, dict[str, Any]]:
    return {
        "camera": {
            "rate_hz": config.camera_hz,
            "width": config.width,
            "height": config.height,
            "depth": config.depth,
            "depth_unit": "mm",
            "codec": FRAME_CODEC,
            "mount": "head, above and behind the robot",
        },
        "microphone": {"rate_hz": config.sample_rate, "channels": 1, "mount": "robot torso", "subtype": AUDIO_SUBTYPE},
        "gripper": {"rate_hz": config.proprio_hz, "channels": ["openness", "force"], "force_unit": "N"},
    }


def _check_output(out: Path, provenance: dict[str, Any]) -> bool:
    """Whether ``out`` holds an earlier run of the same generation (resume); errors if it holds something else."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a folder")
    parent = out if out.exists() else next(p for p in out.parents if p.exists())
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"--out {out}: cannot write in {parent}")
    info = out / DATASET_FILE
    if not info.is_file():
        return False
    old = (yaml.safe_load(info.read_text()) or {}).get("provenance", {})
    if {k: old.get(k) for k in provenance} != provenance:
        raise ConfigError(
            f"{out} holds a dataset generated with other settings ({old.get('generator')}, seed "
            f"{old.get('seed')}, counts {old.get('counts')}); choose another --out"
        )
    return True


def generate_dataset(
    out: str | Path,
    counts: Mapping[str, int] | None = None,
    per_class: int | None = None,
    seed: int = 0,
    workers: int = 1,
    width: int = 640,
    height: int = 480,
    camera_hz: float = 1.0,
    depth: bool = True,
    clean: bool = False,
    name: str = "clue-ai-sim",
    progress: Callable[[int], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> str:
    """Simulate a dataset into ``out`` (resuming an interrupted run of the same settings); returns its fingerprint.

    ``counts`` maps classes to episode numbers (default: the paper's 249); ``per_class`` gives every class
    the same number instead; ``clean`` leaves out the sensor models (exact signals, for debugging).
    ``progress(n)`` is called as episodes finish; ``on_start(done, total)`` once the
    episodes already on disk are known.
    """
    if counts is not None and per_class is not None:
        raise ConfigError("give either counts or per_class, not both")
    if per_class is not None:
        counts = parse_counts(str(per_class))
    counts = check_counts(counts if counts is not None else PAPER_COUNTS)
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    config = SimConfig(width=width, height=height, camera_hz=camera_hz, depth=depth, clean=clean)
    out = Path(out)
    provenance = _provenance(counts, seed, config)
    resume = _check_output(out, provenance)
    writer = DatasetWriter(
        out,
        name=name,
        classes=CLASSES,
        sensors=_sensors(config),
        provenance=provenance,
        frame_codec=FRAME_CODEC,
        jpeg_quality=JPEG_QUALITY,
        audio_subtype=AUDIO_SUBTYPE,
        resume=resume,
    )
    jobs = plan(counts, seed)
    done = writer.complete_ids()
    # in id order (a seeded shuffle): the classes finish evenly mixed, so a partial run is a fair sample
    todo = sorted((job for job in jobs if job.id not in done), key=lambda job: job.id)
    if on_start:
        on_start(len(jobs) - len(todo), len(jobs))
    failures: list[str] = []
    capped = capped_dispatch_env()  # the same bytes on every CPU kind (clue_ai.sim.cpu_dispatch)
    if (workers == 1 or len(todo) <= 1) and started_with(capped):
        for job in todo:
            _collect_one(lambda job=job: _simulate_and_write(job, config, writer), failures, progress)
    elif todo:
        with for_new_processes(capped):  # a spawn-context pool starts its workers within submit
            _run_pool(todo, config, writer, min(workers, len(todo)), progress, failures)
    if failures:
        raise SimulationError(
            f"{len(failures)} of {len(todo)} episodes could not be simulated; the {len(todo) - len(failures)} "
            f"others are written to {out} (not yet fingerprinted):\n" + "\n".join(failures)
        )
    return writer.finalize()


def _run_pool(
    jobs: list[Job], config: SimConfig, writer: DatasetWriter, workers: int, progress, failures: list[str]
) -> None:
    """Run jobs on ``workers`` processes (each with its own pybullet client), keeping at most 2×workers queued."""
    context = multiprocessing.get_context("spawn")
    pending: set[Future] = set()
    queue = iter(jobs)
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=die_with_parent) as pool:
        try:
            for job in queue:
                pending.add(pool.submit(_simulate_and_write, job, config, writer))
                if len(pending) >= 2 * workers:
                    pending = _collect_finished(pending, failures, progress)
            while pending:
                pending = _collect_finished(pending, failures, progress)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _collect_finished(pending: set[Future], failures: list[str], progress) -> set[Future]:
    """Wait until at least one episode finishes, collect those that did; returns the ones still running."""
    finished, still_running = wait(pending, return_when=FIRST_COMPLETED)
    for future in finished:
        _collect_one(future.result, failures, progress)
    return still_running


def _collect_one(result: Callable[[], str], failures: list[str], progress) -> None:
    """Wait for one episode; an episode the simulator cannot produce is listed and the others go on."""
    try:
        result()  # a worker's error is re-raised here
    except SimulationError as error:
        failures.append(str(error))
        return
    except BrokenProcessPool:
        raise ConfigError(
            "a simulation worker died (killed, or out of memory); the episodes written are kept: rerun to resume"
        ) from None
    if progress:
        progress(1)
