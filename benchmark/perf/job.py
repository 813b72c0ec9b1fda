"""Where a whole reproduction's time goes, phase by phase, from the MLflow records of its runs.

Every executed seed run logs ``fit_seconds`` = ``extract_seconds`` (the backbone on frames and the MFCCs
not yet in the store) + ``train_seconds``, and ``test_seconds`` (clean-test prediction, extraction excluded);
its MLflow start and end times give its whole duration. The phases:

* **extraction**: Σ ``extract_seconds`` (training-set features; test-set features extracted during
  evaluation are part of evaluation, as the runs do not log them apart);
* **training**: Σ ``train_seconds``;
* **evaluation**: Σ (run duration − ``fit_seconds``): prediction at every test-noise level (noisy
  features included), scoring, Grad-CAM, logging; ``test_seconds`` shows the clean-test part;
* **simulation**: not in MLflow; with ``dataset`` given, the span of the dataset's file times (first
  episode written → ``dataset.yaml`` finalised), a lower bound that misses the first episode;
* **rendering**: not in MLflow; timed here by rendering the same records again into a temporary
  folder (``render=True``).

The last reproduction is the runs of ``profile`` tagged with the most recent ``git_commit``; runs
copied from another spec (tag ``copied_from``) cost no compute and are only counted. With several
workers the phase sums exceed the wall time; both are given, and how busy the workers were over it
(their run seconds over workers × wall time, from the runs' ``workers`` tag): the rest is a worker
waiting for work, as at a spec's end before specs overlapped (:mod:`benchmark.dispatch`).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from benchmark.records import run_seconds

PHASES = ("simulation", "extraction", "training", "evaluation", "rendering")


def reproduction_runs(run_store, profile: str) -> list:
    """The finished seed runs of the last reproduction of ``profile``: those at its most recent ``git_commit``."""
    experiments = [e.experiment_id for e in run_store.client.search_experiments()]
    if not experiments:
        return []
    runs = run_store._children(experiments, f"attributes.status = 'FINISHED' and tags.profile = '{profile}'")
    if not runs:
        return []
    commit = max(runs, key=lambda r: r.info.start_time).data.tags.get("git_commit", "")
    return [r for r in runs if r.data.tags.get("git_commit", "") == commit]


def simulation_span(dataset: Path) -> float | None:
    """Seconds from the first episode file written to ``dataset.yaml``, or None without both."""
    info = dataset / "dataset.yaml"
    episodes = [p for p in dataset.glob("*/*") if p.is_file()]
    if not info.is_file() or not episodes:
        return None
    return info.stat().st_mtime - min(p.stat().st_mtime for p in episodes)


def job_phases(
    tracking_uri: str, profile: str = "quick", dataset: Path | None = None, render: bool = True
) -> dict[str, Any]:
    """Phase seconds of the last reproduction of ``profile`` recorded at ``tracking_uri`` (see the module doc)."""
    from benchmark.tracking import RunStore

    run_store = RunStore(tracking_uri)
    runs = reproduction_runs(run_store, profile)
    if not runs:
        return {"tracking_uri": tracking_uri, "profile": profile, "runs": 0, "note": "no finished runs recorded"}
    executed = [r for r in runs if "copied_from" not in r.data.tags]
    metric = lambda r, name: float(r.data.metrics.get(name, 0.0))  # noqa: E731
    phases: dict[str, float | None] = {
        "simulation": simulation_span(dataset) if dataset is not None else None,
        "extraction": sum(metric(r, "extract_seconds") for r in executed),
        "training": sum(metric(r, "train_seconds") for r in executed),
        "evaluation": sum(max(0.0, run_seconds(r) - metric(r, "fit_seconds")) for r in executed),
        "rendering": _render_seconds(tracking_uri, runs, profile) if render else None,
    }
    wall = (max(r.info.end_time for r in runs) - min(r.info.start_time for r in runs)) / 1000.0
    by_spec: dict[str, dict[str, float]] = {}
    for r in executed:
        row = by_spec.setdefault(r.data.tags.get("spec", "?"), {"runs": 0, "seconds": 0.0})
        row["runs"] += 1
        row["seconds"] += run_seconds(r)
    return {
        "tracking_uri": tracking_uri,
        "profile": profile,
        "git_commit": runs[0].data.tags.get("git_commit", ""),
        "runs": len(runs),
        "executed": len(executed),
        "copied": len(runs) - len(executed),
        "wall_seconds_of_runs": wall,
        "workers_busy": workers_busy(executed, wall),
        "test_seconds_clean": sum(metric(r, "test_seconds") for r in executed),
        "phases": phases,
        "by_spec": by_spec,
    }


def workers_busy(executed: list, wall: float) -> float | None:
    """The share of the workers' time over ``wall`` seconds that the ``executed`` runs took, from their
    ``workers`` tag; None on a Dask cluster, for runs of differing worker counts, or without the tag."""
    counts = {r.data.tags.get("workers", "") for r in executed}
    count = counts.pop() if len(counts) == 1 else ""
    if not count.isdigit() or int(count) < 1 or wall <= 0:
        return None
    return sum(run_seconds(r) for r in executed) / (int(count) * wall)


def _render_seconds(tracking_uri: str, runs: list, profile: str) -> float | None:
    """Time rendering the recorded specs' tables and figures again, into a folder that is then deleted."""
    from benchmark.render.report import render_reproduction
    from benchmark.spec import load_spec

    names = sorted({r.data.tags["spec"] for r in runs if "spec" in r.data.tags})
    if not names:
        return None
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        render_reproduction([load_spec(name) for name in names], tracking_uri, profile, "perf", Path(out))
        return time.perf_counter() - start


def markdown(job: dict[str, Any]) -> list[str]:
    """The report section for :func:`job_phases`' result."""
    lines = ["## Whole reproduction, phase by phase (MLflow records)", ""]
    if not job.get("executed"):
        return [*lines, f"No finished `{job['profile']}` runs at {job['tracking_uri']}: {job.get('note', '')}", ""]
    lines += [
        f"`{job['profile']}` profile at commit `{job['git_commit'][:10]}`: {job['runs']} runs recorded "
        f"({job['executed']} executed, {job['copied']} copied from other specs); the executed runs span "
        f"{job['wall_seconds_of_runs'] / 60:.1f} min of wall time{_busy(job)}.",
        "",
        "| phase | seconds | share |",
        "| --- | --- | --- |",
    ]
    known = sum(v for v in job["phases"].values() if v is not None)
    notes = {
        "simulation": "not recorded (pass --dataset DIR for the file-time span)",
        "rendering": "not re-timed (records of more than one data folder, or --no-render)",
    }
    for phase in PHASES:
        value = job["phases"][phase]
        cell = f"{value:.1f} | {value / known:.0%}" if value is not None else f"— | {notes[phase]}"
        lines.append(f"| {phase} | {cell} |")
    lines += [
        "",
        f"Evaluation includes {job['test_seconds_clean']:.1f} s of clean-test prediction (extraction excluded); the "
        "rest is the noisy test levels (their features included), scoring, Grad-CAM and logging. Run seconds by spec: "
        + ", ".join(f"{k} {v['seconds']:.0f} s ({v['runs']} runs)" for k, v in sorted(job["by_spec"].items()))
        + ".",
        "",
    ]
    return lines


def _busy(job: dict[str, Any]) -> str:
    busy = job.get("workers_busy")
    return "" if busy is None else f", their workers busy {busy:.1%} of it"
