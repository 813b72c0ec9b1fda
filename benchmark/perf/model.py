"""CLUE-AI performance on this machine against its own limits, measured in the same run.

Limits (:mod:`benchmark.perf.limits`): the fp32 and bf16 GEMM rates (``torch.matmul``, 4096²) and the
streaming memory bandwidth (``c = a + b`` over 3 × 200 MB). Each figure is given as a fraction of
its own limit, the limits measured again right before it (the machine is shared). Only what the CPU
runs natively is measured: without bf16 units every bf16 figure is skipped, and the report lists
them (:mod:`benchmark.perf.native`). A line on stderr says what is being measured, as it starts.

* **extraction**: trunk throughput (frames/s, GFLOP/s at torchvision's published FLOPs × 2) in fp32
  and (with bf16 units) in bf16 autocast, channels-last, eager, and in ``precision: auto``'s precision
  through the compiled trunk (what ``trunk: auto`` runs where a C++ compiler is), vs the GEMM rate of
  the same precision; the features' relative error vs fp32 on the same frames; the targets are read
  on the default row (what ``auto`` runs);
* **training step** of the VGG16-LSTM at the paper's shapes vs its roofline: FLOPs (counted by
  ``torch.utils.flop_counter`` over one real forward + backward) at the fp32 GEMM rate, plus the
  bytes moved at the measured bandwidth (parameters: 4 B read forward + 4 B gradient written +
  fused Adam's 16 B read and 12 B written per parameter; the frames batch: ~9 passes of B·T·D·4 B:
  padding, dropout mask and product, the real-frame gather, the projection's forward and
  backward GEMMs). It runs in a child interpreter with glibc's mmap off for large allocations
  (:data:`benchmark.memory.ALLOCATOR_ENV`, as runs execute; otherwise every 200 MB gradient
  is a fresh mmap that page-faults each step) and with a ``torch.profiler`` summary of one epoch;
  the same step with the LSTM's input projection in bf16 (``ClueAINet(projection="bf16")``; fp32
  master weights and Adam state) is timed beside it where the CPU has bf16 units;
* **seeds together** (:mod:`benchmark.perf.together`): fits per minute of CLUE-AI at the quick and
  standard profiles' shapes, trained one by one vs together (``fit_together``), and one model's step
  against its roofline;
* **store**: backbone passes vs unique entries over a repeated fit, ``identify`` cold and warm, and
  the read cost of a checksummed entry vs a bare ``.npy``;
* **F1 fp32 vs bf16**: one quick CLUE-AI configuration fitted with both precisions on the same
  seeds and splits of a small simulated dataset (with bf16 units only);
* **whole job**: a ``reproduce`` phase by phase from its MLflow records (:mod:`benchmark.perf.job`).

Random backbone weights are used for speed figures: speed does not depend on the values. Writes
``perf.json`` and ``perf.md`` (default ``reports/perf/``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmark.memory import ALLOCATOR_ENV
from benchmark.perf.limits import best_time, gemm_gflops, limits, stream_gb_per_s
from benchmark.perf.native import auto_precision, bf16_units, extraction_rows, native_precisions, skipped
from clue_ai.cluenet import ClueAI, ClueAINet
from clue_ai.cluenet.training import ModelInputs, TrainConfig, seeded, train
from clue_ai.data.episode import Episode
from clue_ai.features import (
    BackboneSpec,
    FeatureStore,
    build_trunk,
    compile_trunk,
    gflop_per_frame,
    read_entry,
    resolve_trunk_mode,
    resolve_weights,
    write_entry,
)
from clue_ai.methods import MethodContext
from clue_ai.preprocess import PreprocessConfig

SECTION_RESULTS = {
    "extraction": "backbones",
    "training": "training",
    "together": "together",
    "store": "store",
    "f1": "f1",
    "job": "job",
}
"""The key of each section's results in ``perf.json``."""
SECTIONS = tuple(SECTION_RESULTS)


def sections_it_would_drop(out: Path, sections: list[str]) -> list[str]:
    """The sections of an earlier report in ``out`` that a run of only ``sections`` would overwrite unmeasured."""
    try:
        earlier = json.loads((out / "perf.json").read_text())
    except (OSError, json.JSONDecodeError):
        return []
    return [name for name, key in SECTION_RESULTS.items() if key in earlier and name not in sections]


TARGETS = {
    "vgg16_extraction_fraction": 0.80,
    "vgg16_extraction_frames_per_s": 25.0,
    "step_over_roofline": 1.5,
    "together_speedup": 5.0,
}
"""Issue 16's targets (the extraction ones read on the row ``precision: auto`` runs: bf16 with bf16 units) and
issue 23's for seeds trained together."""
QUIET_LIMITS = {
    "bf16": "260–324 GFLOP/s fp32 and ~21–29 GB/s on the AMX Xeon",
    "fp32": "171–180 GFLOP/s fp32 and 45–47 GB/s on the AVX2 EPYC",
}
"""The limits measured on a quiet machine of each kind the project runs on, by the precision ``auto`` resolves to
there (bf16 units or not)."""


EXTRACTION_MODES = {
    "fp32": ("fp32", "eager"),
    "bf16": ("bf16", "eager"),
    "fp32_compiled": ("fp32", "compiled"),
    "bf16_compiled": ("bf16", "compiled"),
}
"""What the extraction table can time: (precision, trunk mode) per row (:func:`benchmark.perf.native.extraction_rows`
picks those this CPU runs natively)."""


STARTED = time.perf_counter()


def say(message: str) -> None:
    """Progress on stderr, at once, with the time so far: a perf run takes minutes and its report comes at the end."""
    print(f"perf [{time.perf_counter() - STARTED:4.0f} s]: {message}", file=sys.stderr, flush=True)


def backbone_throughput(name: str, frames: int, batch: int) -> dict[str, Any]:
    """Frames/s of the channels-last trunk in each native precision, eager, and compiled in ``auto``'s precision,
    each beside its GEMM rate.

    The compiled row (then the targets' row, ``default``: what ``precision: auto`` and ``trunk: auto`` run
    here) is there when a C++ compiler is; its compilation time is reported apart, the timing is of the
    compiled code.
    """
    spec = BackboneSpec(name=name, pretrained="random")
    trunk = build_trunk(resolve_weights(spec)).to(memory_format=torch.channels_last)
    x = torch.randn(batch, 3, 224, 224).contiguous(memory_format=torch.channels_last)
    batches = max(1, frames // batch)
    rows, default = extraction_rows(resolve_trunk_mode("auto", "cpu"))
    result: dict[str, Any] = {"backbone": name, "batch": batch, "frames": batches * batch, "default": default}
    outputs = {}
    for row in rows:
        precision, mode = EXTRACTION_MODES[row]
        say(f"extraction: {name}, {precision} {mode}")
        forward = trunk
        if mode == "compiled":
            started = time.perf_counter()
            forward = compile_trunk(trunk)
            with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=precision == "bf16"):
                forward(x)
            result["compile_seconds"] = time.perf_counter() - started

        def run(precision=precision, forward=forward) -> torch.Tensor:
            with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=precision == "bf16"):
                for _ in range(batches):
                    out = forward(x)
            return out.float()

        gemm = gemm_gflops(precision)
        seconds = best_time(run, repeats=2)
        outputs[row] = run()
        fps = batches * batch / seconds
        result[row] = {
            "frames_per_s": fps,
            "gflop_per_s": fps * gflop_per_frame(name),
            "gemm_gflop_per_s": gemm,
            "fraction_of_gemm": fps * gflop_per_frame(name) / gemm,
        }
        if name == "vgg16" and row == result["default"]:  # the backbone with a target: where its time goes
            from torch.profiler import profile

            with profile() as trace:
                run()
            result["profile_default"] = trace.key_averages().table(
                sort_by="self_cpu_time_total", row_limit=8, max_name_column_width=32
            )
    for row in outputs:
        if row != "fp32":
            error = torch.linalg.vector_norm(outputs[row] - outputs["fp32"]) / torch.linalg.vector_norm(outputs["fp32"])
            result[row]["relative_error"] = float(error)
            result[row]["speedup"] = result[row]["frames_per_s"] / result["fp32"]["frames_per_s"]
    return result


def synthetic_episodes(n: int, frames: int, classes: list[str], seed: int = 0) -> list[Episode]:
    """Episodes of 640×480 frames at 1/8 Hz (the paper's sampling sees every one), audio and gripper."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        duration = 8.0 * frames
        proprio_times = np.arange(0, duration, 0.02)
        out.append(
            Episode(
                id=f"ep{i:04d}",
                label=classes[i % len(classes)],
                task="pick-place",
                frames=rng.integers(0, 256, (frames, 480, 640, 3), dtype=np.uint8),
                frame_times=np.arange(frames) * 8.0,
                audio=rng.normal(0, 0.1, int(duration * 16000)).astype(np.float32),
                sample_rate=16000,
                proprio=rng.random((len(proprio_times), 2)).astype(np.float32),
                proprio_times=proprio_times,
                detection_time=duration - 1.0,
            )
        )
    return out


def training_step(episodes: int, frames: int, epochs: int, batch: int = 16) -> dict[str, Any]:
    """Seconds per optimiser step of the full VGG16-LSTM beside its roofline, fp32 and (with bf16 units) with the
    LSTM's input projection under bf16 autocast."""
    from torch.profiler import profile

    batch = min(batch, episodes)
    pre = PreprocessConfig()
    dim = BackboneSpec(name="vgg16").feature_dim()
    rng = np.random.default_rng(0)
    inputs = ModelInputs(
        frames=[rng.random((frames, dim), dtype=np.float32) for _ in range(episodes)],
        audio=rng.normal(size=(episodes, pre.n_mfcc, pre.mfcc_frames)).astype(np.float32),
        proprio=rng.random((episodes, 2, pre.proprio_steps), dtype=np.float32),
    )
    targets = np.arange(episodes) % 7
    dims = {"frames": dim, "audio": (pre.n_mfcc, pre.mfcc_frames), "proprio": pre.proprio_steps}
    steps = epochs * -(-episodes // batch)
    config = TrainConfig(epochs, 1e-4, batch, 0, "cpu")
    with seeded(0):
        net = ClueAINet(dims, 7)
        counter = FlopCounterMode(display=False)
        with counter:
            logits, _ = net(**inputs.batch(list(range(batch)), "cpu"))
            torch.nn.functional.cross_entropy(logits, torch.from_numpy(targets[:batch])).backward()
        net.zero_grad(set_to_none=True)
        flops = counter.get_total_flops()
        parameters = sum(p.numel() for p in net.parameters())
        measured = {}
        for precision in native_precisions():
            net.visual.recurrent.projection = precision
            gemm, bandwidth = gemm_gflops(precision), stream_gb_per_s()
            measured[precision] = {
                "seconds_per_step": best_time(lambda: train(net, inputs, targets, config), repeats=3) / steps,
                "gemm_gflop_per_s": gemm,
                "stream_gb_per_s": bandwidth,
            }
        net.visual.recurrent.projection = "fp32"
        with profile() as trace:
            train(net, inputs, targets, config)
    table = trace.key_averages().table(sort_by="self_cpu_time_total", row_limit=10, max_name_column_width=32)
    fp32 = measured["fp32"]
    parameter_bytes = 36 * parameters
    frames_bytes = 9 * batch * frames * dim * 4
    roofline = {
        "gflop": flops / 1e9,
        "compute_s": flops / 1e9 / fp32["gemm_gflop_per_s"],
        "parameter_bytes": parameter_bytes,
        "frames_bytes": frames_bytes,
        "memory_s": (parameter_bytes + frames_bytes) / 1e9 / fp32["stream_gb_per_s"],
    }
    roofline["seconds"] = roofline["compute_s"] + roofline["memory_s"]
    result = {
        "episodes": episodes,
        "frames": frames,
        "batch": batch,
        "steps_timed": steps,
        "parameters": parameters,
        "roofline": roofline,
        "fp32": {**fp32, "over_roofline": fp32["seconds_per_step"] / roofline["seconds"]},
        "profile_fp32": table,
    }
    if "bf16" in measured:
        result["bf16_projection"] = measured["bf16"]
    return result


def in_child(call: str, env: dict[str, str]) -> dict[str, Any]:
    """``call`` (an expression over this module) in a fresh interpreter with ``env`` added (glibc reads it at start)."""
    code = f"import json; from benchmark.perf.model import *; print(json.dumps({call}))"
    child = subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True, check=False
    )
    if child.returncode != 0:
        raise RuntimeError(f"perf child `{call}` failed:\n{child.stderr[-2000:]}")
    return json.loads(child.stdout.strip().splitlines()[-1])


def entry_read_cost(dim: int = 25088, entries: int = 200) -> dict[str, float]:
    """Microseconds to read one checksummed store entry vs the same array as a bare ``.npy``."""
    array = np.random.default_rng(0).random(dim, dtype=np.float32)
    with tempfile.TemporaryDirectory() as root:
        npz = [Path(root, f"{i}.npz") for i in range(entries)]
        npy = [Path(root, f"{i}.npy") for i in range(entries)]
        for a, b in zip(npz, npy, strict=True):
            write_entry(a, array)
            np.save(b, array)
        checked = best_time(lambda: [read_entry(p) for p in npz], repeats=3) / entries
        bare = best_time(lambda: [np.load(p) for p in npy], repeats=3) / entries
    return {"dim": dim, "checksummed_us": checked * 1e6, "bare_npy_us": bare * 1e6, "ratio": checked / bare}


def store_and_identify(episodes: int, frames: int, backbone: str) -> dict[str, Any]:
    """Store counters over a repeated fit and the cost of ``identify`` (cold and warm), auto precision."""
    classes = ["SAFE", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA"]
    data = synthetic_episodes(episodes, frames, classes)
    with tempfile.TemporaryDirectory() as root:
        store = FeatureStore(root, batch_size=16)
        for episode in data:
            episode.dataset_fingerprint = "sha256:perf"  # as if loaded from a dataset: features cached by id
        ctx = MethodContext(classes=classes, features=store, device=store.device)
        method = ClueAI(backbone=backbone, pretrained="random", epochs=1)
        start = time.perf_counter()
        method.fit(data, ctx)
        first_fit = time.perf_counter() - start
        first = store.stats_dict()
        store.reset_stats()
        start = time.perf_counter()
        ClueAI(backbone=backbone, pretrained="random", epochs=1).fit(data, ctx)
        second_fit = time.perf_counter() - start
        second = store.stats_dict()
        entries = sum(1 for _ in Path(root, "visual").rglob("*.npz"))
        cold_episode = synthetic_episodes(1, frames, classes, seed=99)[0]
        cold_episode.id, cold_episode.dataset_fingerprint = "cold", "sha256:perf"
        start = time.perf_counter()
        method.predict_proba([cold_episode], ctx)  # what `clue-ai identify` costs without the explanation
        cold = time.perf_counter() - start
        warm = best_time(lambda: method.predict_proba([data[0]], ctx), repeats=5)
    return {
        "backbone": backbone,
        "episodes": episodes,
        "frames_per_episode": frames,
        "provenance": method.provenance,
        "first_run": {**first, "seconds": first_fit, "unique_entries": entries},
        "second_run": {**second, "seconds": second_fit},
        "identify_seconds": {"cold": cold, "warm": warm},
        "entry_read": entry_read_cost(BackboneSpec(name=backbone).feature_dim()),
    }


def f1_by_precision(dataset: Path, per_class: int, seeds: int, backbone: str) -> dict[str, Any]:
    """Weighted test F1 of the quick CLUE-AI configuration with fp32 and bf16 features, same seeds and splits."""
    from clue_ai.data import Dataset
    from clue_ai.metrics import score
    from clue_ai.sim import generate_dataset
    from clue_ai.splits import stratified_split

    if not (dataset / "dataset.yaml").is_file():
        workers = min(2, os.cpu_count() or 1)
        generate_dataset(dataset, per_class=per_class, seed=0, workers=workers, width=320, height=240)
    data = Dataset.open(dataset)
    params = {"backbone": backbone, "pretrained": "random", "epochs": 15, "lr": 1e-3, "batch_size": 4}
    rows: dict[str, list[float]] = {"fp32": [], "bf16": []}
    with tempfile.TemporaryDirectory() as root:
        store = FeatureStore(root)
        for seed in range(seeds):
            split = stratified_split(data.ids, data.labels, data.fingerprint, seed, 0.3)
            train_set, test_set = [data.load(i) for i in split.train], [data.load(i) for i in split.test]
            ctx = MethodContext(classes=data.classes, seed=seed, features=store, device="cpu")
            for precision in rows:
                method = ClueAI({**params, "precision": precision})
                method.fit(train_set, ctx)
                predicted = method.predict(test_set, ctx)
                rows[precision].append(score([e.label for e in test_set], predicted, data.classes).f1)
    return {
        "dataset": str(dataset),
        "episodes": len(data.ids),
        "params": params,
        "seeds": seeds,
        "f1": rows,
        "mean": {k: float(np.mean(v)) for k, v in rows.items()},
    }


def markdown(results: dict[str, Any]) -> str:
    from benchmark.perf.job import markdown as job_markdown

    lim = results["limits"]
    lines = [
        "# CLUE-AI performance against this machine's limits",
        "",
        f"Machine: {results['machine']}, {results['threads']} torch threads, torch {results['torch']}; bf16 units: "
        f"{', '.join(results['cpu_bf16_units']) or 'none'} → `precision: auto` resolves to "
        f"**{results['auto_precision']}** here. Load at the start: `{results['load_start']}`; at the end: "
        f"`{results['load_end']}` (every ratio is measured side by side, in this run).",
        "",
        "| limit | at the start | at the end |",
        "| --- | --- | --- |",
    ]
    for precision in ("fp32", "bf16"):
        key = f"gemm_{precision}_gflop_per_s"
        cells = [f"{lim[key]:.0f} GFLOP/s", f"{results['limits_end'][key]:.0f} GFLOP/s"] if key in lim else ["—"] * 2
        lines.append(f"| GEMM {precision} (4096², torch.matmul) | {cells[0]} | {cells[1]} |")
    lines += [
        f"| streaming add (3 × 200 MB) | {lim['stream_gb_per_s']:.1f} GB/s | "
        f"{results['limits_end']['stream_gb_per_s']:.1f} GB/s |",
        "",
    ]
    lines += skipped_lines(results)
    if "backbones" in results:
        lines += [
            "## Backbone extraction (trunk, channels-last, random weights, 224×224)",
            "",
            "| backbone | batch | precision | trunk | frames/s | GFLOP/s | GEMM rate of the precision just before | "
            "of it | speed-up vs fp32 | feature error vs fp32 |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for row in results["backbones"]:
            for mode, (precision, trunk) in EXTRACTION_MODES.items():
                if mode not in row:
                    continue
                r = row[mode]
                extra = f"{r['speedup']:.2f}× | {r['relative_error']:.2%}" if "speedup" in r else "| "
                trunk_text = f"**{trunk}** (default)" if mode == row["default"] else trunk
                lines.append(
                    f"| {row['backbone']} | {row['batch']} | {precision} | {trunk_text} | {r['frames_per_s']:.1f} | "
                    f"{r['gflop_per_s']:.0f} | {r['gemm_gflop_per_s']:.0f} | {r['fraction_of_gemm']:.0%} | {extra} |"
                )
        compiles = [
            f"{row['backbone']} {row['compile_seconds']:.0f} s"
            for row in results["backbones"]
            if "compile_seconds" in row
        ]
        if compiles:
            lines += ["", f"Compiling (once per process and backbone, not in the rates above): {', '.join(compiles)}."]
        lines.append("")
        for row in results["backbones"]:
            if "profile_default" in row:
                lines += [
                    f"Where {row['backbone']}'s default ({row['default'].replace('_', ' ')}) extraction time goes "
                    "(torch.profiler, self CPU time):",
                    "",
                ]
                lines += ["```", row["profile_default"].rstrip(), "```", ""]
    if "together" in results:
        from benchmark.perf.together import markdown as together_markdown

        lines += together_markdown(results["together"])
    if "training" in results:
        t = results["training"]
        roof, fp32, bf16 = t["roofline"], t["fp32"], t.get("bf16_projection")
        lines += [
            "## VGG16-LSTM training step vs its roofline",
            "",
            f"Full model, paper shapes: batch {t['batch']} × {t['frames']} frames of 25 088 features, "
            f"{t['parameters'] / 1e6:.1f} M parameters, {t['steps_timed']} steps timed (glibc mmap off, as demo and "
            "reproduce run).",
            "",
            "| term | amount | at | seconds |",
            "| --- | --- | --- | --- |",
            f"| FLOPs (flop_counter, forward + backward) | {roof['gflop']:.1f} GFLOP | "
            f"{fp32['gemm_gflop_per_s']:.0f} GFLOP/s fp32 GEMM | {roof['compute_s']:.3f} |",
            f"| parameter traffic (36 B/parameter: forward, gradient, fused Adam) | "
            f"{roof['parameter_bytes'] / 1e9:.2f} GB | {fp32['stream_gb_per_s']:.1f} GB/s | "
            f"{roof['parameter_bytes'] / 1e9 / fp32['stream_gb_per_s']:.3f} |",
            f"| frames-batch traffic (~9 passes) | {roof['frames_bytes'] / 1e9:.2f} GB | "
            f"{fp32['stream_gb_per_s']:.1f} GB/s | {roof['frames_bytes'] / 1e9 / fp32['stream_gb_per_s']:.3f} |",
            f"| **roofline** | | | **{roof['seconds']:.3f}** |",
            f"| measured step, fp32 | | | **{fp32['seconds_per_step']:.3f}** = "
            f"**{fp32['over_roofline']:.2f}× the roofline** |",
        ]
        if bf16 is not None:
            lines.append(
                f"| measured step, LSTM input projection in bf16 (fp32 master weights, fused Adam) | | | "
                f"{bf16['seconds_per_step']:.3f} ({fp32['seconds_per_step'] / bf16['seconds_per_step']:.2f}× "
                "fp32's speed) |"
            )
        lines.append("")
        if "training_default_allocator" in results:
            d = results["training_default_allocator"]["fp32"]
            lines += [
                f"With glibc's default allocator (in this process) the fp32 step takes {d['seconds_per_step']:.3f} s "
                f"= {d['over_roofline']:.2f}× the roofline.",
                "",
            ]
        lines += ["Where a step's time goes (torch.profiler, one fp32 epoch, self CPU time):", "", "```"]
        lines += [t["profile_fp32"].rstrip(), "```", ""]
    if "store" in results:
        s = results["store"]
        e = s["entry_read"]
        lines += [
            f"## Feature store and identify ({s['backbone']}, {s['episodes']} episodes × {s['frames_per_episode']} "
            f"frames, precision {s['provenance'].get('precision')})",
            "",
            "| run | backbone passes | frames extracted | cache hits | seconds |",
            "| --- | --- | --- | --- | --- |",
        ]
        for name in ("first_run", "second_run"):
            r = s[name]
            lines.append(
                f"| {name.replace('_', ' ')} | {r['forward_passes']} | {r['frames_extracted']} | {r['cache_hits']} | "
                f"{r['seconds']:.1f} |"
            )
        lines += [
            "",
            f"Unique store entries: {s['first_run']['unique_entries']}. identify: "
            f"{s['identify_seconds']['cold'] * 1000:.0f} ms cold (frames through the backbone), "
            f"{s['identify_seconds']['warm'] * 1000:.0f} ms warm (features cached).",
            f"Reading one checksummed entry ({e['dim']} floats, CRC-32 verified): {e['checksummed_us']:.0f} µs vs "
            f"{e['bare_npy_us']:.0f} µs for a bare .npy ({e['ratio']:.1f}×).",
            f"Run provenance (what every run records): `{json.dumps(s['provenance'], sort_keys=True)}`",
            "",
        ]
    if "f1" in results:
        f = results["f1"]
        lines += [
            "## F1 with fp32 and bf16 features",
            "",
            f"CLUE-AI `{json.dumps(f['params'])}` on {f['episodes']} simulated episodes (`{f['dataset']}`), "
            f"70/30 stratified splits, seeds 0–{f['seeds'] - 1}, the same splits and seeds for both precisions.",
            "",
            "| precision | " + " | ".join(f"seed {k}" for k in range(f["seeds"])) + " | mean |",
            "| --- | " + " | ".join("---" for _ in range(f["seeds"])) + " | --- |",
        ]
        for p in ("fp32", "bf16"):
            lines.append(f"| {p} | " + " | ".join(f"{v:.3f}" for v in f["f1"][p]) + f" | {f['mean'][p]:.3f} |")
        lines.append("")
    if "job" in results:
        lines += job_markdown(results["job"])
    return "\n".join(lines + target_lines(results))


def target_lines(results: dict[str, Any]) -> list[str]:
    """Issue 16's targets, met or not in this run, with the load they were measured under."""
    met = results["targets_met"]
    if not met:
        return []
    vgg = next((row for row in results.get("backbones", []) if row["backbone"] == "vgg16"), None)
    rows = []
    if vgg is not None:
        default = vgg[vgg["default"]]
        precision, trunk = EXTRACTION_MODES[vgg["default"]]
        name = f"VGG16 {precision} extraction ({trunk})"
        rows.append((f"{name} ≥ 80 % of the {precision} GEMM rate", f"{default['fraction_of_gemm']:.0%}"))
        ceiling = default["gemm_gflop_per_s"] / gflop_per_frame("vgg16")  # every FLOP at the GEMM rate
        reach = "" if ceiling >= TARGETS["vgg16_extraction_frames_per_s"] else f": out of reach in {precision}"
        value = f"{default['frames_per_s']:.1f} frames/s (the {precision} GEMM rate allows {ceiling:.1f}{reach})"
        rows.append((f"{name} ≥ 25 frames/s", value))
    for row in results.get("together", []):
        name = f"{row['models']} seeds together ≥ 5× the fits per minute ({row['profile']}, {row['streams']})"
        rows.append((name, f"{row['speedup']:.2f}×"))
    if "training" in results:
        rows.append(("training step ≤ 1.5× its roofline", f"{results['training']['fp32']['over_roofline']:.2f}×"))
    lines = ["## Targets", "", "| target | this run | met |", "| --- | --- | --- |"]
    lines += [
        f"| {name} | {value} | {'yes' if ok else '**no**'} |"
        for (name, value), ok in zip(rows, met.values(), strict=True)
    ]
    cores = os.cpu_count() or 1
    one_minute = [float(results[key].split()[0]) for key in ("load_start", "load_end")]
    measured = (
        f"Measured at a load average of {results['load_start']} (start) / {results['load_end']} (end) on {cores} "
        f"cores: the fp32 GEMM rate was {results['limits']['gemm_fp32_gflop_per_s']:.0f} GFLOP/s and the bandwidth "
        f"{results['limits']['stream_gb_per_s']:.1f} GB/s (quiet figures of this kind: "
        f"{QUIET_LIMITS[results['auto_precision']]}, docs/model.md)."
    )
    if max(one_minute) > cores + 0.5:  # this process keeps the cores busy itself: more than that is other work
        measured += (
            " Other jobs shared the cores: every rate, the limits included, swings between neighbouring "
            "measurements, so the fractions above say more about the neighbours than about the code; the profiler "
            "summaries say where the time went."
        )
    else:
        measured += " Nothing else ran: the load is this benchmark's own."
    lines += ["", measured, ""]
    return lines


def skipped_lines(results: dict[str, Any]) -> list[str]:
    """Under the limits: what this run did not measure because the CPU would have emulated it."""
    if not results.get("skipped"):
        return []
    return [
        "**Not measured on this CPU**: " + "; ".join(results["skipped"]) + ". It has no bf16 units (AMX, AVX512-BF16): "
        "torch emulates bf16 here, many times slower than fp32 (one 4096² bf16 product did not finish in 10 minutes "
        "on such a CPU), and `precision: auto` extracts in fp32, so no run of the suite computes in bf16 here; the "
        "targets are read on the fp32 row.",
        "",
    ]


def verdicts(results: dict[str, Any]) -> dict[str, bool]:
    """Whether each of issue 16's targets was met in this run."""
    out: dict[str, bool] = {}
    vgg = next((row for row in results.get("backbones", []) if row["backbone"] == "vgg16"), None)
    if vgg is not None:
        default = vgg[vgg["default"]]
        out["vgg16_extraction_fraction"] = default["fraction_of_gemm"] >= TARGETS["vgg16_extraction_fraction"]
        out["vgg16_extraction_frames_per_s"] = default["frames_per_s"] >= TARGETS["vgg16_extraction_frames_per_s"]
    for row in results.get("together", []):
        out[f"together_{row['profile']}_{row['streams']}"] = row["speedup"] >= TARGETS["together_speedup"]
    if "training" in results:
        out["step_over_roofline"] = results["training"]["fp32"]["over_roofline"] <= TARGETS["step_over_roofline"]
    return out


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    parser.add_argument("--frames", type=int, default=32, help="frames per backbone throughput measurement")
    parser.add_argument("--batch", type=int, default=16, help="backbone batch size")
    parser.add_argument("--backbones", default="vgg16,resnet18,alexnet", help="comma-separated backbones to time")
    parser.add_argument("--train-episodes", type=int, default=32, help="episodes of the timed training epochs")
    parser.add_argument("--train-frames", type=int, default=8, help="frames per episode in the timed epochs")
    parser.add_argument("--train-epochs", type=int, default=3, help="epochs per timed training call")
    parser.add_argument("--together-models", type=int, default=10, help="models trained one by one vs together")
    parser.add_argument("--together-epochs", type=int, default=1, help="epochs per timed training of them")
    parser.add_argument("--together-repeats", type=int, default=2, help="alternate timings of each (fastest counts)")
    parser.add_argument("--store-episodes", type=int, default=8, help="episodes of the repeated-run measurement")
    parser.add_argument("--store-backbone", default="vgg16", help="backbone of the repeated-run and identify runs")
    parser.add_argument("--f1-dataset", type=Path, default=Path("data/perf-f1"), help="simulated when absent")
    parser.add_argument("--f1-per-class", type=int, default=3, help="episodes per class when simulating it")
    parser.add_argument("--f1-seeds", type=int, default=2, help="seeds (splits) of the F1 comparison")
    parser.add_argument("--f1-backbone", default="vgg16", help="backbone of the F1 comparison")
    parser.add_argument("--from-mlflow", default=None, help="tracking URI of the reproduction (default ./mlflow.db)")
    parser.add_argument("--profile", default="quick", help="profile of the reproduction to break down")
    parser.add_argument("--dataset", type=Path, default=None, help="its dataset folder (simulation time from files)")
    parser.add_argument("--out", type=Path, default=Path("reports/perf"), help="output folder")
    args = parser.parse_args(argv)
    sections = [s for s in args.sections.split(",") if s]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        parser.error(f"unknown sections {unknown}; choose from {list(SECTIONS)}")
    dropped = sections_it_would_drop(args.out, sections)
    if dropped:  # a partial run must not lose what an earlier one measured
        parser.error(
            f"{args.out / 'perf.json'} holds the sections {dropped} of an earlier run, which this run would drop: "
            "measure them too (--sections) or write elsewhere (--out DIR)"
        )
    precisions = native_precisions()
    results: dict[str, Any] = {
        "machine": platform.processor() or platform.machine(),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cpu_bf16_units": list(bf16_units()),
        "auto_precision": auto_precision(),
        "skipped": skipped(sections),
        "load_start": load(),
    }
    for text in results["skipped"]:
        say(f"skipping {text}: no bf16 units, torch would emulate bf16")
    say(f"limits: GEMM {', '.join(precisions)}, bandwidth")
    results["limits"] = limits(precisions)
    if "extraction" in sections:
        results["backbones"] = [backbone_throughput(b, args.frames, args.batch) for b in args.backbones.split(",")]
    if "training" in sections:
        say("training step, glibc mmap off (child interpreter)")
        call = f"training_step({args.train_episodes}, {args.train_frames}, {args.train_epochs})"
        results["training"] = in_child(call, ALLOCATOR_ENV)
        say("training step, default allocator")
        results["training_default_allocator"] = training_step(args.train_episodes, args.train_frames, args.train_epochs)
    if "together" in sections:
        from benchmark.perf.together import fits_together

        say(f"{args.together_models} models trained one by one vs together (quick and standard shapes)")
        results["together"] = fits_together(args.together_models, args.together_epochs, args.together_repeats)
    if "store" in sections:
        say(f"store and identify ({args.store_backbone})")
        results["store"] = store_and_identify(args.store_episodes, 4, args.store_backbone)
    if "f1" in sections and "bf16" in precisions:
        say(f"F1 with fp32 and bf16 features ({args.f1_backbone}, {args.f1_seeds} seeds)")
        results["f1"] = f1_by_precision(args.f1_dataset, args.f1_per_class, args.f1_seeds, args.f1_backbone)
    if "job" in sections:
        say("whole job from the MLflow records")
        from benchmark.perf.job import job_phases
        from benchmark.tracking import DEFAULT_DB, resolve_tracking_uri

        uri = resolve_tracking_uri(args.from_mlflow)
        if args.from_mlflow is None and not Path(DEFAULT_DB).is_file():  # do not create an empty store
            note = f"no ./{DEFAULT_DB}: run a reproduction here or pass --from-mlflow URI"
            results["job"] = {"tracking_uri": uri, "profile": args.profile, "runs": 0, "note": note}
        else:
            results["job"] = job_phases(uri, args.profile, args.dataset)
    say("limits again")
    results["limits_end"] = limits(precisions)
    results["load_end"] = load()
    results["targets_met"] = verdicts(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "perf.json").write_text(json.dumps(results, indent=2))
    report = markdown(results)
    (args.out / "perf.md").write_text(report)
    print(report)
    return results
