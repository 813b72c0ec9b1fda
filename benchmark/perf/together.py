"""Seeds trained together vs one by one: fits per minute of CLUE-AI at the quick and standard profiles' shapes.

For each configuration (the full model and vision alone, at each profile's training-set size, batch and
LSTM width, on 1280 EfficientNet-Lite0 features) ``models`` networks are trained for ``epochs`` epochs
one after another with :func:`clue_ai.cluenet.training.train` and then as one stacked computation with
:func:`clue_ai.cluenet.stacked.train_stacked`, alternately, ``repeats`` times, on the same thread(s); the
ratio of the fastest times is the speed-up in fits per minute. Beside it, one model's training step
against its roofline: FLOPs of a forward + backward (``torch.utils.flop_counter``) at the fp32 GEMM rate
plus the bytes every step must move at the streaming bandwidth (each parameter: 4 B read forward, 4 B
gradient written, fused Adam's 16 B read and 12 B written; the per-model floor that no batching over
models removes, as every model has its own weights).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmark.perf.limits import gemm_gflops, stream_gb_per_s
from clue_ai.cluenet.network import ClueAINet
from clue_ai.cluenet.stacked import train_stacked
from clue_ai.cluenet.training import ModelInputs, TrainConfig, seeded, standardise, train
from clue_ai.preprocess import PreprocessConfig

FEATURES = 1280  # EfficientNet-Lite0, average-pooled: the quick and standard profiles' visual stream
CONFIGS = {
    # profile: (training episodes, batch, LSTM units) as the profile trains CLUE-AI
    "quick": (35, 4, 256),
    "standard": (199, 16, 256),
}
STREAMS = {"full model": ("frames", "audio", "proprio"), "vision alone": ("frames",)}
PARAMETER_BYTES = 36  # per parameter and step: see the module docstring


def _inputs(episodes: int, modalities: tuple[str, ...], seed: int) -> tuple[ModelInputs, np.ndarray, dict]:
    pre = PreprocessConfig()
    rng = np.random.default_rng(seed)
    inputs = ModelInputs(
        frames=[rng.normal(size=(rng.integers(4, 7), FEATURES)).astype(np.float32) for _ in range(episodes)],
        audio=rng.normal(size=(episodes, pre.n_mfcc, pre.mfcc_frames)).astype(np.float32),
        proprio=rng.normal(size=(episodes, 2, pre.proprio_steps)).astype(np.float32),
    )
    dims = {"frames": FEATURES, "audio": (pre.n_mfcc, pre.mfcc_frames), "proprio": pre.proprio_steps}
    for modality in set(dims) - set(modalities):
        setattr(inputs, modality, None)
        del dims[modality]
    return inputs, rng.integers(0, 7, episodes), dims


def _models(models: int, episodes: int, modalities: tuple[str, ...], batch: int, hidden: int, epochs: int):
    """Each model's network (built and standardised as a fit does), inputs, targets, config and RNG state."""
    out = []
    for seed in range(models):
        inputs, targets, dims = _inputs(episodes, modalities, seed)
        with seeded(seed):
            net = ClueAINet(dims, 7, hidden, frame_reference="first", stream_dropout=0.3)
            standardise(net, inputs)
            state = torch.get_rng_state()
        out.append((net, inputs, targets, TrainConfig(epochs, 5e-4, batch, seed, "cpu"), state))
    return out


def _alone(models: list) -> float:
    start = time.perf_counter()
    for net, inputs, targets, config, state in models:
        with seeded(config.seed):
            torch.set_rng_state(state)
            train(net, inputs, targets, config)
    return time.perf_counter() - start


def _together(models: list) -> float:
    start = time.perf_counter()
    with seeded(0):
        train_stacked(*(list(column) for column in zip(*models, strict=True)))
    return time.perf_counter() - start


def step_roofline(net: ClueAINet, inputs: ModelInputs, batch: int, gemm_gflop_per_s: float, gb_per_s: float) -> dict:
    """One training step's FLOPs and parameter bytes, and the seconds they take at the machine's limits."""
    counter = FlopCounterMode(display=False)
    with counter:
        logits, _ = net(**inputs.batch(list(range(batch)), "cpu"))
        torch.nn.functional.cross_entropy(logits, torch.zeros(batch, dtype=torch.long)).backward()
    net.zero_grad(set_to_none=True)
    flops = counter.get_total_flops()
    parameters = sum(p.numel() for p in net.parameters())
    compute_s, memory_s = flops / 1e9 / gemm_gflop_per_s, PARAMETER_BYTES * parameters / 1e9 / gb_per_s
    return {"gflop": flops / 1e9, "parameters": parameters, "compute_s": compute_s, "memory_s": memory_s}


def fits_together(
    models: int, epochs: int, repeats: int, limits: dict[str, float] | None = None, configs: dict = CONFIGS
) -> list[dict[str, Any]]:
    """Every configuration's times alone and together, its speed-up and its step against the roofline, on one
    thread: as a benchmark run trains with ``--workers`` equal to the cores. The roofline's limits are measured
    on that one thread too, unless given."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        limits = limits or {"gemm_fp32_gflop_per_s": gemm_gflops("fp32"), "stream_gb_per_s": stream_gb_per_s()}
        return [row for config in configs.items() for row in _configuration(models, epochs, repeats, limits, *config)]
    finally:
        torch.set_num_threads(threads)


def _configuration(
    models: int, epochs: int, repeats: int, limits: dict[str, float], profile: str, shape: tuple[int, int, int]
) -> list[dict[str, Any]]:
    episodes, batch, hidden = shape
    rows = []
    for streams, modalities in STREAMS.items():
        alone, together = [], []
        for _ in range(repeats):  # alternately: a slow spell of the shared machine hits both
            alone.append(_alone(_models(models, episodes, modalities, batch, hidden, epochs)))
            together.append(_together(_models(models, episodes, modalities, batch, hidden, epochs)))
        steps = epochs * -(-episodes // batch)
        net, inputs = _models(1, episodes, modalities, batch, hidden, epochs)[0][:2]
        roof = step_roofline(net, inputs, batch, limits["gemm_fp32_gflop_per_s"], limits["stream_gb_per_s"])
        rows.append(
            {
                "profile": profile,
                "streams": streams,
                "episodes": episodes,
                "batch": batch,
                "hidden": hidden,
                "models": models,
                "steps": steps,
                "alone_s": min(alone),
                "together_s": min(together),
                "speedup": min(alone) / min(together),
                "fits_per_minute_alone": 60 * models / min(alone),
                "fits_per_minute_together": 60 * models / min(together),
                "step_alone_s": min(alone) / models / steps,
                "step_together_s": min(together) / models / steps,
                "roofline": roof,
                "limits_one_thread": limits,
            }
        )
    return rows


def markdown(rows: list[dict[str, Any]]) -> list[str]:
    lines = [
        "## Seeds trained together vs one by one (CLUE-AI, `fit_together`)",
        "",
        f"{rows[0]['models']} models of each configuration, each its own data, seed and dropout masks, trained one "
        "after another and as one stacked computation, alternately (fastest of the repeats); one model's step "
        "beside its roofline (FLOPs at the fp32 GEMM rate + 36 B per parameter at the streaming bandwidth, both "
        f"measured on the one thread the fits ran on: {rows[0]['limits_one_thread']['gemm_fp32_gflop_per_s']:.0f} "
        f"GFLOP/s, {rows[0]['limits_one_thread']['stream_gb_per_s']:.1f} GB/s): the floor per model that "
        "batching over models cannot remove.",
        "",
        "| profile | streams | episodes, batch, units | fits/min alone | together | speed-up | step alone | "
        "step per model together | roofline per model (compute + memory) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        roof = r["roofline"]
        floor = roof["compute_s"] + roof["memory_s"]
        lines.append(
            f"| {r['profile']} | {r['streams']} | {r['episodes']}, {r['batch']}, {r['hidden']} | "
            f"{r['fits_per_minute_alone']:.1f} | {r['fits_per_minute_together']:.1f} | **{r['speedup']:.2f}×** | "
            f"{1000 * r['step_alone_s']:.1f} ms | {1000 * r['step_together_s']:.1f} ms | {1000 * floor:.1f} ms "
            f"({roof['gflop']:.2f} GFLOP, {roof['parameters'] / 1e6:.2f} M parameters) |"
        )
    return [*lines, ""]


__all__ = ["CONFIGS", "fits_together", "markdown", "step_roofline"]
