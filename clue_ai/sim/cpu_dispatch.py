"""The same simulated bytes from the same seed on every x86-64 CPU: numerical kernels capped at x86-64-v3.

numpy, OpenBLAS and OpenCV choose their SIMD kernels by the CPU when they load, and kernels of different
widths round differently. Measured on the AVX2 kind (7 episodes, one per class, 320×240): OpenBLAS's SSE3
kernels instead of its AVX2 ones changed one episode's physics entirely (every file) and two episodes'
metadata in the last digits; OpenCV's SSE3 paths changed 31 camera frames; numpy's baseline kernels
changed nothing. Without a cap the project's two machine kinds simulated different quick datasets from
one seed (``sha256:a645a86a…`` on the AMX Xeon, ``063a9230…`` on the AVX2 EPYC).

Both kinds have x86-64-v3 (AVX2, FMA), so simulation runs with every library held there:
OpenBLAS's Haswell kernels (numpy's and OpenCV's own copy), numpy without its AVX-512 targets, OpenCV
without its AVX-512 and AVX-VNNI paths. The settings are read when a library loads, so
:func:`clue_ai.sim.generate.generate_dataset` simulates in worker processes started with them
(:func:`capped_dispatch_env`) unless this process was (:func:`clue_ai.environment.started_with`).
On the AVX2 kind the cap is what the libraries choose anyway, so its data are unchanged by it.
"""

from __future__ import annotations

from clue_ai.machine import cpu_flags

NUMPY_ABOVE_V3 = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
"""numpy's dispatch targets beyond x86-64-v3 (``numpy._core._multiarray_umath.__cpu_dispatch__``)."""
OPENCV_ABOVE_V3 = {
    "AVX512-SKX": {"avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"},
    "AVX512-CLX": {"avx512_vnni"},
    "AVX_VNNI": {"avx_vnni"},
}
"""OpenCV's dispatched paths beyond AVX2, by the /proc/cpuinfo flags that enable them: naming one the CPU
lacks makes OpenCV print a warning, so only those it has are turned off."""


def capped_dispatch_env(flags: set[str] | None = None) -> dict[str, str]:
    """The environment that holds numpy, OpenBLAS and OpenCV at x86-64-v3 on a CPU with ``flags``."""
    flags = cpu_flags() if flags is None else flags
    env = {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": " ".join(NUMPY_ABOVE_V3)}
    opencv = [name for name, needs in OPENCV_ABOVE_V3.items() if needs <= flags]
    if opencv:
        env["OPENCV_CPU_DISABLE"] = ",".join(opencv)
    return env


__all__ = ["capped_dispatch_env"]
