"""This machine's CPU as /proc/cpuinfo describes it: one reader for ``clue-ai doctor``, the precision
``precision: auto`` resolves to, the simulator's kernel cap and the CPU each benchmark run records."""

from __future__ import annotations

import platform
from pathlib import Path

CPUINFO = Path("/proc/cpuinfo")

BF16_FLAGS = ("amx_bf16", "avx512_bf16")
"""/proc/cpuinfo flags of the units that run bf16 faster than fp32 (AMX tiles, AVX512-BF16 dot products)."""


def cpu_info(cpuinfo: Path = CPUINFO) -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (``model name``, ``flags``...); empty where there is none."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in text.split("\n\n", 1)[0].splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields[key.strip()] = value.strip()
    return fields


def cpu_flags(cpuinfo: Path = CPUINFO) -> set[str]:
    """This CPU's feature flags (empty where /proc/cpuinfo cannot be read)."""
    return set(cpu_info(cpuinfo).get("flags", "").split())


def cpu_description(cpuinfo: Path = CPUINFO) -> str:
    """One line saying which kind of machine this is: the CPU's model and its bf16 units, e.g. ``AMD EPYC; no bf16
    units`` (a run records it: the two kinds' numerics differ)."""
    info = cpu_info(cpuinfo)  # read once: every run records it
    flags = info.get("flags", "").split()
    units = [flag for flag in BF16_FLAGS if flag in flags]
    model = info.get("model name") or platform.processor() or platform.machine()
    return f"{model}; " + (f"bf16 units {', '.join(units)}" if units else "no bf16 units")


__all__ = ["BF16_FLAGS", "cpu_description", "cpu_flags", "cpu_info"]
