"""Entry points: ``demo`` (the main job), ``tests`` (what CI runs), ``lint``, ``reproduce``, ``perf``.

``tests``, ``demo``, ``reproduce``, ``perf``, ``scaleout`` and ``gpu-check`` run in one shared environment,
``.nox/clue-ai`` (the suite with its test and postgres extras: torch alone is several GB, once is enough);
``lint`` has its own with only ruff.
The suite is installed editable, and reinstalled only when ``pyproject.toml`` changed since (its
dependencies or entry points); delete ``.nox/clue-ai`` to rebuild the environment from scratch.
``CLUE_AI_TORCH_INDEX=https://download.pytorch.org/whl/cpu nox -s demo`` first installs torch from that
index (the CPU build, without the CUDA libraries) when the environment is created.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
from pathlib import Path

import nox

nox.options.sessions = ["lint", "tests"]
nox.options.reuse_venv = "yes"
nox.options.default_venv_backend = "venv"  # the standard library's: no uv or virtualenv needed


class _NoUvNotice(logging.Filter):
    """nox probes for uv before every session, even one with the venv backend, and logs its absence."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != "uv binary not found."


logging.getLogger("nox").addFilter(_NoUvNotice())

SHARED_ENV = Path(".nox") / "clue-ai"
BIN = SHARED_ENV / ("Scripts" if os.name == "nt" else "bin")
INSTALLED = SHARED_ENV / "installed-pyproject.toml"  # the pyproject.toml the environment was installed from

# glibc: serve large allocations from the heap and keep them, rather than a fresh mmap per allocation whose
# pages fault in on first touch; CLUE-AI training allocates a 200 MB gradient each step (docs/model.md).
# benchmark.memory.ALLOCATOR_ENV, for the driving process (a local pool's workers get it from the driver)
ALLOCATOR_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(16 << 30)}


def _in_shared_env(session: nox.Session, *command: str, env: dict[str, str] | None = None) -> None:
    """Run ``command`` (a program of the shared environment) there, creating and updating it first."""
    python = str(BIN / "python")
    if not (BIN / "python").exists():
        session.run(sys.executable, "-m", "venv", str(SHARED_ENV), external=True)
        if index := os.environ.get("CLUE_AI_TORCH_INDEX"):
            session.run(python, "-m", "pip", "install", "torch", "torchvision", "--index-url", index, external=True)
    if not INSTALLED.exists() or INSTALLED.read_bytes() != Path("pyproject.toml").read_bytes():
        session.run(python, "-m", "pip", "install", "--quiet", "-e", ".[test,postgres]", external=True)
        shutil.copyfile("pyproject.toml", INSTALLED)
    path = f"{BIN.resolve()}{os.pathsep}{os.environ.get('PATH', '')}"
    session.run(
        str(BIN / command[0]),
        *command[1:],
        env={"PATH": path, "VIRTUAL_ENV": str(SHARED_ENV.resolve()), **(env or {})},
        external=True,
    )


@nox.session(venv_backend="none")
def tests(session: nox.Session) -> None:
    """The test suite (what CI runs): unit and small end-to-end tests, all on CPU."""
    _in_shared_env(session, "pytest", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff lint and format check."""
    session.install("ruff==0.17.7")  # pinned: formatting rules change between releases
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")


@nox.session(venv_backend="none")
def demo(session: nox.Session) -> None:
    """The main job: simulate the default dataset if absent, reproduce every table and figure (quick profile)."""
    # one run per core (up to 4; each run then gets cores/workers torch threads), unless told otherwise
    workers = [] if "--workers" in session.posargs else ["--workers", str(min(os.cpu_count() or 1, 4))]
    _in_shared_env(session, "clue-ai", "reproduce", "--profile", "quick", *workers, *session.posargs, env=ALLOCATOR_ENV)


@nox.session(venv_backend="none")
def reproduce(session: nox.Session) -> None:
    """The full reproduction (``nox -s reproduce -- --profile paper``; meant for a GPU machine)."""
    _in_shared_env(session, "clue-ai", "reproduce", *(session.posargs or ["--profile", "paper"]), env=ALLOCATOR_ENV)


@nox.session(venv_backend="none")
def perf(session: nox.Session) -> None:
    """CLUE-AI performance against the machine's measured limits (GEMM rates, bandwidth): bf16/fp32 extraction, the
    training step vs its roofline, store, fp32-vs-bf16 F1, the last reproduction phase by phase → reports/perf/.

    Sizes are options: ``nox -s perf -- --frames 64 --from-mlflow URI`` (see ``python -m benchmark.perf -h``).
    """
    _in_shared_env(session, "python", "-m", "benchmark.perf", *session.posargs)  # times both allocators itself


@nox.session(venv_backend="none")
def scaleout(session: nox.Session) -> None:
    """The scale-out check on real servers over loopback: PostgreSQL, an MLflow server, a Dask scheduler and two
    workers, two bench drivers and two tuning processes (``python -m benchmark.scaleout``; docs/tuning-and-scaling.md).
    Installs PostgreSQL from Debian's packages when it is absent (as root)."""
    _in_shared_env(session, "python", "-m", "benchmark.scaleout", *session.posargs)


@nox.session(name="gpu-check", venv_backend="none")
def gpu_check(session: nox.Session) -> None:
    """On a CUDA machine: install, simulate a reduced dataset, run a timed subset of the paper profile and project the
    whole one → reports/perf/gpu.md (``nox -s gpu-check -- --dry-run`` runs a minute-sized version on the CPU)."""
    _in_shared_env(session, "python", "-m", "benchmark.perf.gpu_check", *session.posargs, env=ALLOCATOR_ENV)
