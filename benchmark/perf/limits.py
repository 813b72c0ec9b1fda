"""The machine's own limits, measured: GEMM rates per precision and streaming memory bandwidth.

Every other figure of the perf report is a fraction of one of these, measured in the same process
(the machine is shared, so a rate measured an hour apart would not compare).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import torch

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def best_time(fn: Callable[[], Any], repeats: int) -> float:
    """The fastest of ``repeats`` timed calls after one warm-up (the machine is shared: best is least noisy)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def gemm_gflops(precision: str = "fp32", n: int = 4096, repeats: int = 6) -> float:
    """``torch.matmul`` of two ``n × n`` matrices in ``precision`` (fp32 or bf16), GFLOP/s (2n³ FLOPs)."""
    a = torch.randn(n, n, dtype=DTYPES[precision])
    b = torch.randn(n, n, dtype=DTYPES[precision])
    return 2 * n**3 / best_time(lambda: torch.matmul(a, b), repeats) / 1e9


def stream_gb_per_s(megabytes: int = 200, repeats: int = 5) -> float:
    """Streaming add ``c = a + b`` over three fp32 arrays of ``megabytes`` each: bytes read + written per second."""
    n = megabytes * (1 << 20) // 4
    a, b, c = torch.randn(n), torch.randn(n), torch.empty(n)
    return 3 * 4 * n / best_time(lambda: torch.add(a, b, out=c), repeats) / 1e9


def limits(precisions: Sequence[str] = ("fp32", "bf16")) -> dict[str, float]:
    """The GEMM rate of each of ``precisions`` (those the CPU runs natively: an emulated one only wastes
    minutes) and the streaming bandwidth."""
    rates = {f"gemm_{precision}_gflop_per_s": gemm_gflops(precision) for precision in precisions}
    return {**rates, "stream_gb_per_s": stream_gb_per_s()}
