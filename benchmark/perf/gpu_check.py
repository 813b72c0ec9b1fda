"""A prepared GPU check: a reduced ``paper`` reproduction, timed phase by phase and projected to the whole one.

``nox -s gpu-check`` (or ``python -m benchmark.perf.gpu_check``) on a CUDA machine: checks the
environment, simulates a reduced dataset (3 episodes per class at the paper's 640×480), runs a
subset of the ``paper`` profile's specs with the paper's epochs and seeds — every backbone of
``feature_extraction`` and the two baselines of ``comparative``, sized to finish in ≤ 8 min on one
H100 — renders their report, and writes ``reports/perf/gpu.md``: per-phase times (simulation timed
here, the runs' from their MLflow records, rendering timed here) and the projection for the whole
``paper`` profile (goal: ≤ 15 min on one H100).

The projection scales each measured run to the paper's 249 episodes: training by epochs × training
episodes, evaluation by test episodes × noise levels, extraction once per backbone configuration
over all episodes (the store shares features across seeds and specs), simulation by episodes;
every paper run is costed by the measured run of its method and backbone (CLUE-AI's default VGG16
when not measured); runs that share a config hash count once (the runner copies them). Evaluation
re-extracts noisy test features per seed, so the projection errs high.

``--dry-run`` does all of it on the CPU in a few minutes (2 episodes of each of 2 classes at
160×120, 2 backbones, 1 seed, 2 epochs) and marks the report DRY RUN: it tests the check, not the GPU.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from clue_ai.errors import ConfigError
from clue_ai.sim.scenarios import CLASSES

PAPER_EPISODES = 249
GOAL_SECONDS = 15 * 60
PAPER_EPOCHS = 40


@dataclass(frozen=True)
class CheckPlan:
    """What the check simulates and runs; ``seeds``/``epochs`` None = the paper profile's."""

    counts: dict[str, int]  # episodes per class of the reduced dataset
    width: int
    height: int
    specs: dict[str, list[str] | None]  # spec → variant labels (None: all)
    seeds: int | None = None
    epochs: int | None = None
    workers: int = 4
    sim_workers: int = field(default_factory=lambda: max(1, (os.cpu_count() or 1) - 1))


GPU_PLAN = CheckPlan(
    dict.fromkeys(CLASSES, 3), 640, 480, {"feature_extraction": None, "comparative": ["HMM", "Violet-LSTM"]}
)
DRY_PLAN = CheckPlan({"SAFE": 2, "LOC": 2}, 160, 120, {"feature_extraction": ["AlexNet", "ResNet18 w/ AP"]}, 1, 2, 1, 2)
"""The dry run: the two cheapest classes to simulate, 2 episodes each (a stratified split needs 2 per class)."""


def environment(dry_run: bool) -> dict[str, Any]:
    """What the check runs on; without CUDA only a dry run may go on."""
    import torch

    cuda = torch.cuda.is_available()
    env = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cuda_available": cuda,
        "cpu_count": os.cpu_count(),
        "free_disk_gb": shutil.disk_usage(".").free / 1e9,
    }
    if cuda:
        env |= {
            "gpu": torch.cuda.get_device_name(0),
            "gpu_memory_gb": torch.cuda.get_device_properties(0).total_memory / 1e9,
            "cuda": torch.version.cuda,
            "bf16": torch.cuda.is_bf16_supported(),
        }
    elif not dry_run:
        raise ConfigError("no CUDA device visible to torch: the GPU check needs one (--dry-run runs it on the CPU)")
    return env


def write_profile(plan: CheckPlan, folder: Path) -> Path:
    """The ``paper`` profile, reduced as ``plan`` says, as a profile YAML the runner reads."""
    from benchmark.spec import load_profile

    paper = load_profile("paper")
    profile: dict[str, Any] = {
        "description": "gpu-check: the paper profile on a reduced dataset",
        "seeds": plan.seeds or paper.seeds,
        "params": dict(paper.params),
        "datasets": {"default": {"path": "gpu-check"}},
    }
    if plan.epochs is not None:
        epochs = {"epochs": plan.epochs}
        profile["params"] |= {"clue-ai": epochs, "violet-lstm": epochs, "ipca-hmm": {"audio_params": epochs}}
    path = folder / "gpu-check-profile.yaml"
    path.write_text(yaml.safe_dump(profile, sort_keys=False))
    return path


def check_specs(plan: CheckPlan) -> list:
    from benchmark.spec import load_spec

    specs = []
    for name, labels in plan.specs.items():
        spec = load_spec(name)
        if labels is not None:
            spec = spec.model_copy(update={"variants": [v for v in spec.variants if v.label in labels], "outputs": []})
        specs.append(spec)
    return specs


def _cost_key(method: str, params: dict[str, Any]) -> tuple[str, str, str]:
    return (method, str(params.get("backbone", "")), str(params.get("pooling", "")))


def measured_costs(runs: list) -> dict[tuple[str, str, str], dict[str, float]]:
    """Per (method, backbone, pooling), means over seeds: extraction per training episode, training per
    epoch and training episode, evaluation per test episode and noise level."""
    import json

    from benchmark.records import run_seconds

    grouped: dict[tuple[str, str, str], list[dict[str, float]]] = {}
    for run in runs:
        if "copied_from" in run.data.tags:
            continue
        p, m = run.data.params, run.data.metrics
        train_n, test_n = max(1.0, m.get("train_episodes", 1.0)), max(1.0, m.get("test_episodes", 1.0))
        params = {k.removeprefix("params."): v for k, v in p.items() if k.startswith("params.")}
        epochs = int(params.get("epochs", params.get("audio_params.epochs", 1)) or 1)
        levels = len(json.loads(p.get("test_noise", "[0.0]")))
        grouped.setdefault(_cost_key(run.data.tags.get("method", ""), params), []).append(
            {
                "extract_per_train_episode": m.get("extract_seconds", 0.0) / train_n,
                "train_per_epoch_episode": m.get("train_seconds", 0.0) / epochs / train_n,
                "eval_per_test_episode_level": (run_seconds(run) - m.get("fit_seconds", 0.0)) / test_n / levels,
            }
        )
    return {key: {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]} for key, rows in grouped.items()}


def project(costs: dict, paper_runs: list, simulation_per_episode: float, render_seconds: float) -> dict[str, Any]:
    """Seconds of the whole paper profile, phase by phase, from the measured costs (see the module doc)."""
    fallback_key = ("clue-ai", "vgg16", "auto") if ("clue-ai", "vgg16", "auto") in costs else next(iter(costs))
    fallback = costs[fallback_key]
    unique = {run.config_hash: run for run in paper_runs}
    phases = {"simulation": simulation_per_episode * PAPER_EPISODES, "extraction": 0.0, "training": 0.0}
    phases |= {"evaluation": 0.0, "rendering": render_seconds}
    extracted: set[tuple[str, str, str]] = set()
    unmeasured: set[str] = set()
    for run in unique.values():
        key = _cost_key(run.method, run.params)
        cost = costs.get(key)
        if cost is None:
            unmeasured.add("/".join(k for k in key if k))
            cost = fallback
        train_episodes = PAPER_EPISODES * (1 - run.test_size)
        epochs = run.params.get("epochs", (run.params.get("audio_params") or {}).get("epochs", 1))
        phases["training"] += cost["train_per_epoch_episode"] * epochs * train_episodes
        phases["evaluation"] += (
            cost["eval_per_test_episode_level"] * PAPER_EPISODES * run.test_size * len(run.test_noise)
        )
        if key not in extracted:
            extracted.add(key)
            phases["extraction"] += cost["extract_per_train_episode"] * PAPER_EPISODES
    return {
        "runs": len(paper_runs),
        "unique_runs": len(unique),
        "phases": phases,
        "seconds": sum(phases.values()),
        "costed_by_fallback": sorted(unmeasured),
        "fallback": "/".join(k for k in fallback_key if k),
    }


def paper_runs(dataset: Path) -> list:
    """Every run of the whole paper profile (its configs, on ``dataset``'s classes; only counted). An optional spec
    whose data the profile does not configure (``sim2real``'s real recordings) would not run: it is not counted."""
    from benchmark.datasets import unconfigured
    from benchmark.plan import expand
    from benchmark.spec import load_profile, load_spec, suite_specs
    from clue_ai.data import Dataset

    data = Dataset.open(dataset)
    profile = load_profile("paper")
    runs = []
    for spec in (load_spec(name) for name in suite_specs()):
        if unconfigured(spec, profile) is None:
            runs += expand(spec, "paper", profile, dataset, "paper", data.classes)
    return runs


def run_check(plan: CheckPlan, workdir: Path, device: str) -> dict[str, Any]:
    """Simulate, run, render and project; returns every figure the report shows."""
    from benchmark.perf.job import job_phases, reproduction_runs
    from benchmark.render.report import render_reproduction
    from benchmark.runner import run_specs
    from benchmark.settings import BenchOptions
    from benchmark.tracking import RunStore, resolve_tracking_uri
    from clue_ai.sim import generate_dataset

    data_dir = workdir / "data"
    start = time.perf_counter()
    generate_dataset(
        data_dir / "gpu-check",
        counts=plan.counts,
        seed=0,
        workers=plan.sim_workers,
        width=plan.width,
        height=plan.height,
    )
    simulation = time.perf_counter() - start
    profile = write_profile(plan, workdir)
    options = BenchOptions(
        profile=str(profile),
        workers=plan.workers,
        tracking_uri=resolve_tracking_uri(None, workdir),
        workdir=workdir,
        data_dir=data_dir,
        cache_dir=workdir / "cache",
        simulate_missing=False,
        device=device,
    )
    specs = check_specs(plan)
    start = time.perf_counter()
    result = run_specs(specs, options)
    runs_wall = time.perf_counter() - start
    if result.failures:
        raise ConfigError(f"{len(result.failures)} GPU-check runs failed; first: {result.failures[0].error}")
    start = time.perf_counter()
    render_reproduction(specs, options.resolved_tracking_uri, options.profile, "gpu-check", workdir / "reports")
    rendering = time.perf_counter() - start
    job = job_phases(options.resolved_tracking_uri, str(profile), render=False)
    job["phases"] |= {"simulation": simulation, "rendering": rendering}
    episodes = sum(plan.counts.values())
    runs = reproduction_runs(RunStore(options.resolved_tracking_uri), str(profile))
    projection = project(measured_costs(runs), paper_runs(data_dir / "gpu-check"), simulation / episodes, rendering)
    check_train = sum(r.data.metrics.get("train_episodes", 0.0) for r in runs) / max(1, len(runs))
    paper_train = PAPER_EPISODES * (1 - check_specs(plan)[0].test_size)
    return {
        "training_scale": (PAPER_EPOCHS * paper_train) / ((plan.epochs or PAPER_EPOCHS) * max(1.0, check_train)),
        "plan": asdict(plan),
        "episodes": episodes,
        "runs_executed": result.executed,
        "runs_wall_seconds": runs_wall,
        "check_wall_seconds": simulation + runs_wall + rendering,
        "job": job,
        "projection": projection,
    }


def markdown(env: dict[str, Any], check: dict[str, Any], dry_run: bool) -> str:
    plan, job, proj = check["plan"], check["job"], check["projection"]
    title = "# GPU check" + (
        " — DRY RUN (CPU, reduced sizes: the numbers test the check, not a GPU)" if dry_run else ""
    )
    device = env.get("gpu", "no GPU (CPU)")
    specs = ", ".join(
        f"{name} ({', '.join(labels) if labels else 'all variants'})" for name, labels in plan["specs"].items()
    )
    lines = [
        title,
        "",
        f"Device: {device}; torch {env['torch']}, CUDA {env.get('cuda', '—')}, bf16 {env.get('bf16', '—')}, "
        f"{env['cpu_count']} CPU cores, {env['free_disk_gb']:.0f} GB free disk.",
        "",
        f"Reduced dataset: {check['episodes']} episodes ({', '.join(f'{k} {v}' for k, v in plan['counts'].items())}, "
        f"{plan['width']}×{plan['height']}). Specs: {specs}; "
        f"seeds {plan['seeds'] or 'paper'}, epochs {plan['epochs'] or 'paper'}, {plan['workers']} run workers. "
        f"{check['runs_executed']} runs executed in {check['runs_wall_seconds']:.0f} s; the whole check took "
        f"{check['check_wall_seconds']:.0f} s (goal ≤ 480 s on one H100).",
        "",
        "| phase | this check (s) | projected whole paper profile (s) |",
        "| --- | --- | --- |",
    ]
    for phase in ("simulation", "extraction", "training", "evaluation", "rendering"):
        lines.append(f"| {phase} | {job['phases'][phase]:.1f} | {proj['phases'][phase]:.0f} |")
    verdict = "meets" if proj["seconds"] <= GOAL_SECONDS else "misses"
    lines += [
        f"| **total** | {check['check_wall_seconds']:.0f} (wall) | **{proj['seconds']:.0f} = "
        f"{proj['seconds'] / 60:.1f} min** ({verdict} the 15 min goal) |",
        "",
        f"Run phases are sums over runs ({plan['workers']} ran at once; the projection is a sequential sum, so with "
        f"{plan['workers']} workers on one device the wall time would be lower by up to that factor). The paper "
        f"profile has {proj['runs']} runs, {proj['unique_runs']} distinct configs. Costed by the measured "
        f"{proj['fallback']} run (not measured themselves): {', '.join(proj['costed_by_fallback']) or 'none'}.",
        "",
        f"Training is scaled by epochs × training episodes (×{check['training_scale']:.0f} from this check to the "
        "paper); per-run fixed costs inside `train_seconds` (MFCCs, data loading) are scaled with it, so a check "
        "with fewer than the paper's 40 epochs (the dry run) overstates training.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dry-run", action="store_true", help="run a minute-sized version on the CPU")
    parser.add_argument("--out", type=Path, default=Path("reports/perf/gpu.md"), help="the report file")
    parser.add_argument("--workdir", type=Path, default=None, help="data, store and MLflow (default: a temp folder)")
    args = parser.parse_args(argv)
    try:
        env = environment(args.dry_run)
        plan = DRY_PLAN if args.dry_run else GPU_PLAN
        with tempfile.TemporaryDirectory(prefix="gpu-check-") as scratch:
            workdir = args.workdir or Path(scratch)
            workdir.mkdir(parents=True, exist_ok=True)
            check = run_check(plan, workdir.resolve(), "cpu" if args.dry_run else "cuda")
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report = markdown(env, check, args.dry_run)
    args.out.write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
