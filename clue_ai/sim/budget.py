"""Measuring the simulator's cost: core-seconds per episode for each (class, task), extrapolated to a dataset.

Run ``python -m clue_ai.sim.budget`` to time one episode of every (class, task) pair at the default sensor
settings (including rejected attempts and encoding) and project the paper-sized dataset's core-seconds
and disk size. CPU time, not wall time, is measured, so other load on the machine matters less.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from clue_ai.data import DatasetWriter
from clue_ai.sim.generate import AUDIO_SUBTYPE, FRAME_CODEC, JPEG_QUALITY, PAPER_COUNTS, plan
from clue_ai.sim.scenarios import CLASSES, TASKS
from clue_ai.sim.simulate_one import SimConfig, simulate_episode


def measure(config: SimConfig, seed: int = 0, seeds: int = 1) -> dict[tuple[str, str], dict[str, float]]:
    """Core-seconds (simulation+rendering, encoding), bytes on disk and attempts per episode of each (class,
    task), averaged over ``seeds`` episodes (one seed's attempts are luck: FCA needs 1 to 10)."""
    runs: dict[tuple[str, str], list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        writer = DatasetWriter(
            Path(tmp) / "ds",
            "budget",
            CLASSES,
            frame_codec=FRAME_CODEC,
            jpeg_quality=JPEG_QUALITY,
            audio_subtype=AUDIO_SUBTYPE,
        )
        pairs = [(label, task) for label in CLASSES for task in TASKS[label]]
        for repeat in range(seeds):
            for k, (label, task) in enumerate(pairs):
                started = time.process_time()
                episode = simulate_episode(label, seed + k + 1000 * repeat, f"m{k}-{repeat}", task, config)
                simulated = time.process_time()
                folder = writer.write(episode)
                written = time.process_time()
                size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
                runs.setdefault((label, task), []).append(
                    {
                        "simulate_s": simulated - started,
                        "encode_s": written - simulated,
                        "bytes": size,
                        "attempts": episode.meta["attempt"] + 1,
                    }
                )
    return {pair: {key: float(np.mean([r[key] for r in rs])) for key in rs[0]} for pair, rs in runs.items()}


def project(results: dict[tuple[str, str], dict[str, float]], counts: dict[str, int]) -> dict[str, float]:
    """Totals for a dataset of ``counts``, weighting each (class, task) by how often the plan uses it."""
    jobs = plan(counts, seed=0)
    core = sum(results[(j.label, j.task)]["simulate_s"] + results[(j.label, j.task)]["encode_s"] for j in jobs)
    size = sum(results[(j.label, j.task)]["bytes"] for j in jobs)
    return {"episodes": len(jobs), "core_s": core, "core_s_per_episode": core / len(jobs), "bytes": size}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--camera-hz", type=float, default=1.0)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=1, help="episodes per (class, task), averaged")
    args = parser.parse_args()
    config = SimConfig(width=args.width, height=args.height, camera_hz=args.camera_hz)
    results = measure(config, seeds=args.seeds)
    print("class  task        attempts  simulate_s  encode_s  MB")
    for (label, task), r in results.items():
        print(
            f"{label:6} {task:11} {r['attempts']:8.1f}  {r['simulate_s']:10.2f}  {r['encode_s']:8.2f}  "
            f"{r['bytes'] / 1e6:5.2f}"
        )
    total = project(results, PAPER_COUNTS)
    print(
        f"paper dataset: {total['episodes']} episodes, {total['core_s_per_episode']:.2f} core-s per episode, "
        f"{total['core_s']:.0f} core-s = {total['core_s'] / args.cores / 60:.1f} min on {args.cores} cores, "
        f"{total['bytes'] / 1e9:.2f} GB"
    )
    print(
        "mean simulate_s per class:",
        {c: round(float(np.mean([r["simulate_s"] for (lb, _), r in results.items() if lb == c])), 2) for c in CLASSES},
    )


if __name__ == "__main__":
    main()
