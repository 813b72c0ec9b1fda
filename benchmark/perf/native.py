"""What the perf run measures on this CPU: the precisions it runs natively, nothing it would emulate.

Without bf16 units (AMX, AVX512-BF16) torch emulates bf16 — on such a CPU one 4096² bf16 product did
not finish in 10 minutes — and ``precision: auto`` resolves to fp32, so no run of the suite computes in
bf16 there. The bf16 GEMM limit, the bf16 extraction rows, the training step with its input projection
in bf16 and the fp32-vs-bf16 F1 are then skipped, and the report says so (:func:`skipped`). The targets
are read on the extraction row ``precision: auto`` and ``trunk: auto`` run here (:func:`extraction_rows`).
"""

from __future__ import annotations

from collections.abc import Sequence

from clue_ai.features import backbones

SKIPPED_WITHOUT_BF16 = {
    "limits": "the bf16 GEMM limit",
    "extraction": "the bf16 extraction rows (eager and compiled)",
    "training": "the training step with the LSTM's input projection in bf16",
    "f1": "the F1 with fp32 and bf16 features (section f1)",
}
"""What needs bf16 units, by the section that would measure it (``limits`` is measured in every run)."""


def bf16_units() -> tuple[str, ...]:
    return backbones.cpu_bf16_units()


def auto_precision() -> str:
    """What ``precision: auto`` extracts in on this CPU."""
    return backbones.resolve_precision("auto", "cpu")


def native_precisions() -> tuple[str, ...]:
    """The precisions this CPU computes natively: fp32, and bf16 where it has bf16 units."""
    return ("fp32", "bf16") if auto_precision() == "bf16" else ("fp32",)


def extraction_rows(trunk_mode: str) -> tuple[list[str], str]:
    """The extraction rows to time (each native precision eagerly; ``auto``'s precision compiled too when
    ``trunk: auto`` compiles here) and the default row, the one ``precision: auto`` and ``trunk: auto`` run."""
    rows = list(native_precisions())
    default = f"{auto_precision()}_compiled" if trunk_mode == "compiled" else auto_precision()
    if default not in rows:
        rows.append(default)
    return rows, default


def skipped(sections: Sequence[str]) -> list[str]:
    """What this run leaves unmeasured because this CPU would emulate it (empty with bf16 units)."""
    if "bf16" in native_precisions():
        return []
    return [text for name, text in SKIPPED_WITHOUT_BF16.items() if name == "limits" or name in sections]


__all__ = ["auto_precision", "bf16_units", "extraction_rows", "native_precisions", "skipped"]
