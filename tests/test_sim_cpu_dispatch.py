"""Simulation runs with numpy's, OpenBLAS's and OpenCV's kernels held at x86-64-v3, on whichever CPU kind."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

from clue_ai.environment import for_new_processes, started_with
from clue_ai.sim import generate
from clue_ai.sim.cpu_dispatch import NUMPY_ABOVE_V3, capped_dispatch_env

AVX2_EPYC = {"avx", "avx2", "fma", "f16c", "bmi2", "vaes"}
AMX_XEON = AVX2_EPYC | {
    "avx512f",
    "avx512cd",
    "avx512bw",
    "avx512dq",
    "avx512vl",
    "avx512_vnni",
    "avx_vnni",
    "amx_bf16",
}
CV_CPU_AVX512_SKX = 256  # OpenCV's feature id (cvdef.h)


def test_opencv_is_told_to_leave_out_only_the_paths_the_cpu_has():
    """Naming a path the CPU lacks makes OpenCV print a warning at import, so the AVX2 kind names none."""
    assert capped_dispatch_env(AVX2_EPYC) == {
        "OPENBLAS_CORETYPE": "Haswell",
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    }
    assert capped_dispatch_env(AMX_XEON)["OPENCV_CPU_DISABLE"] == "AVX512-SKX,AVX512-CLX,AVX_VNNI"
    assert "OPENCV_CPU_DISABLE" not in capped_dispatch_env(AVX2_EPYC | {"avx512f"})  # not the whole SKX set


def kernels_in_use() -> dict[str, object]:
    """In a worker: each loaded OpenBLAS's kernel set, numpy's targets beyond x86-64-v3, OpenCV's AVX-512."""
    import cv2  # loads OpenCV's own OpenBLAS
    import threadpoolctl
    from numpy._core._multiarray_umath import __cpu_features__

    return {
        "openblas": [i["architecture"] for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"],
        "numpy_above_v3": [name for name in NUMPY_ABOVE_V3 if __cpu_features__.get(name)],
        "opencv_avx512": cv2.checkHardwareSupport(CV_CPU_AVX512_SKX),
        "started_capped": started_with(capped_dispatch_env()),
    }


def test_a_worker_started_with_the_cap_runs_the_same_kernels_on_either_kind():
    """Without the cap OpenCV's OpenBLAS runs its Zen kernels on the AVX2 EPYC and numpy's its AVX-512 ones
    on the AMX Xeon: this fails on both kinds."""
    spawn = multiprocessing.get_context("spawn")
    with for_new_processes(capped_dispatch_env()), ProcessPoolExecutor(1, mp_context=spawn) as pool:
        seen = pool.submit(kernels_in_use).result()
    blas = seen.pop("openblas")  # numpy's, OpenCV's and scipy's own copies
    assert len(blas) >= 2 and set(blas) == {"Haswell"}
    assert seen == {"numpy_above_v3": [], "opencv_avx512": False, "started_capped": True}


def test_datasets_are_simulated_in_workers_started_with_the_cap(tmp_path, monkeypatch):
    """A process not started with the cap (this one) hands even one worker's episodes to a capped pool, and its
    own environment is as before afterwards."""
    assert not started_with(capped_dispatch_env())
    seen: dict[str, str | None] = {}

    def pool(jobs, config, writer, workers, progress, failures):
        seen.update({name: os.environ.get(name) for name in capped_dispatch_env()}, workers=str(workers))
        for job in jobs:
            generate._simulate_and_write(job, config, writer)

    monkeypatch.setattr(generate, "_run_pool", pool)
    before = dict(os.environ)
    generate.generate_dataset(tmp_path / "d", counts={"SAFE": 1}, workers=1, width=64, height=48, depth=False)
    assert seen == {**capped_dispatch_env(), "workers": "1"}
    assert dict(os.environ) == before
