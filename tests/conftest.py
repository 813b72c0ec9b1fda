"""Shared fixtures: small, synthetic episodes and native datasets built in the test itself."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from clue_ai.data import DatasetWriter, Episode

PAPER_CLASSES = ["SAFE", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA"]
REPO = Path(__file__).resolve().parent.parent
# what running Python and pytest writes in the tree by design (bytecode, tool caches, the nox and dev venvs)
TOOL_CACHES = ("__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis", ".nox", ".venv", ".egg-info")


def repo_changes(repo: Path = REPO) -> set[str] | None:
    """``git status`` lines of files that are not in the repository: untracked ones, and ignored folders or
    files (collapsed: listing every file of ``.nox`` would take seconds), minus tool caches; None outside git.
    Edits to tracked files are not counted (a developer may be editing while the tests run). Ignored paths are
    those that match a pattern (``--ignored=matching``), which git lists without walking them: ``traditional``
    walks every ignored folder, 0.2–0.5 s a call beside ``.nox`` and ``data/``, 3–8 minutes over the suite's two
    calls a test."""

    def status(*options: str) -> list[str]:
        command = ["git", "-C", str(repo), "status", "--porcelain", *options]
        return subprocess.run(command, capture_output=True, text=True, check=True).stdout.splitlines()

    try:
        lines = status("--untracked-files=all") + status("--untracked-files=normal", "--ignored=matching")
    except (OSError, subprocess.CalledProcessError):  # no git, or not a checkout (an sdist)
        return None
    added = (line for line in lines if line.startswith(("??", "!!")))
    return {line for line in added if not any(part in line for part in TOOL_CACHES)}


def _fail_on_leftovers(before: set[str] | None, who: str) -> None:
    after = repo_changes()
    if before is not None and after is not None and after - before:
        pytest.fail(f"{who} left files in the repository {REPO}: {sorted(after - before)}", pytrace=False)


@pytest.fixture(scope="session", autouse=True)
def eager_trunks():
    """Backbones run eagerly in the tests, child processes included: compiling a trunk costs seconds per
    process and store, and ``trunk: auto`` is eager where no C++ compiler is found. The tests of the compiled
    trunk name a real compiler again (``compiled_trunks``)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("CXX", str(REPO / "no-c++-compiler-in-the-tests"))
        yield


@pytest.fixture
def compiled_trunks(monkeypatch):
    """A real C++ compiler for ``trunk: auto`` (skips where there is none). Inductor reads $CXX once, when
    its config is first imported, which may have been under ``eager_trunks``: its setting is patched too."""
    import shutil

    from torch._inductor import config as inductor_config

    compiler = shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")
    if compiler is None:
        pytest.skip("no C++ compiler: torch.compile cannot build a CPU trunk here")
    monkeypatch.setenv("CXX", compiler)
    monkeypatch.setattr(inductor_config.cpp, "cxx", (None, compiler))


@pytest.fixture(autouse=True)
def clean_tree():
    """Fail the test that leaves files in the repository: tests write only under their temp dirs."""
    before = repo_changes()
    yield
    _fail_on_leftovers(before, "the test")


@pytest.fixture(scope="session", autouse=True)
def clean_tree_session():
    """The same for module- and session-scoped fixtures, which are set up before a test's own check starts."""
    before = repo_changes()
    yield
    _fail_on_leftovers(before, "the test session (a module- or session-scoped fixture)")


def make_episode(
    episode_id: str = "ep0",
    label: str = "SAFE",
    seed: int = 0,
    n_frames: int = 6,
    frame_hz: float = 1.0,
    size: tuple[int, int] = (48, 64),
    duration: float | None = None,
    sample_rate: int = 8000,
    proprio_hz: float = 50.0,
    depth: bool = False,
    anomaly_time: float | None = None,
    detection_time: float | None = None,
) -> Episode:
    """A random but valid episode with every stream; times start at 0."""
    rng = np.random.default_rng(seed)
    duration = duration if duration is not None else n_frames / frame_hz
    frame_times = np.arange(n_frames) / frame_hz
    n_audio = int(duration * sample_rate)
    n_proprio = int(duration * proprio_hz)
    proprio_times = np.arange(n_proprio) / proprio_hz
    proprio = np.stack([rng.uniform(0, 1, n_proprio), rng.uniform(0, 20, n_proprio)], axis=1).astype(np.float32)
    return Episode(
        id=episode_id,
        label=label,
        task="pick-place",
        frames=rng.integers(0, 256, (n_frames, *size, 3), dtype=np.uint8),
        frame_times=frame_times,
        depth=rng.integers(0, 5000, (n_frames, *size), dtype=np.uint16) if depth else None,
        audio=rng.normal(0, 0.1, n_audio).astype(np.float32),
        sample_rate=sample_rate,
        proprio=proprio,
        proprio_times=proprio_times,
        anomaly_time=anomaly_time,
        detection_time=detection_time,
        meta={"source": "test", "seed": seed},
    )


def write_dataset(root: Path, episodes: list[Episode], classes: list[str] | None = None, **kwargs) -> Path:
    writer = DatasetWriter(root, name="test", classes=classes or PAPER_CLASSES, **kwargs)
    for episode in episodes:
        writer.write(episode)
    writer.finalize()
    return root


def fake_checkpoint(folder: Path, name: str, monkeypatch) -> Path:
    """A generated state dict saved under a torchvision-style name whose hash prefix is its own.

    It tests lookup and identity only: the file is random weights, never ImageNet's.
    """
    folder.mkdir(parents=True, exist_ok=True)
    import torch
    import torchvision

    from clue_ai.features.backbones import file_sha256

    torch.manual_seed(11)
    scratch = folder / "scratch.pth"
    torch.save(getattr(torchvision.models, name)().state_dict(), scratch)
    path = folder / f"{name}-{file_sha256(scratch)[:8]}.pth"
    scratch.rename(path)
    from clue_ai.features import backbones

    real = backbones.imagenet_file_name
    monkeypatch.setattr(backbones, "imagenet_file_name", lambda n: path.name if n == name else real(n))
    return path


@pytest.fixture
def small_dataset(tmp_path: Path) -> Path:
    """Two episodes per paper class, all streams present."""
    episodes = [
        make_episode(
            f"{label.lower()}-{k}",
            label,
            seed=10 * i + k,
            anomaly_time=None if label == "SAFE" else 2.0,
            detection_time=None if label == "SAFE" else 3.5,
        )
        for i, label in enumerate(PAPER_CLASSES)
        for k in range(2)
    ]
    return write_dataset(tmp_path / "ds", episodes)


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory) -> str:
    """A real ``mlflow server`` on loopback with a SQLite backend and a served artifact store."""
    import shutil
    import subprocess
    import time
    import urllib.request

    root = tmp_path_factory.mktemp("mlflow-server")
    port = _free_port()
    command = [
        shutil.which("mlflow") or "mlflow",
        "server",
        "--backend-store-uri",
        f"sqlite:///{root / 'mlflow.db'}",
        "--artifacts-destination",
        str(root / "artifacts"),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    log = (root / "server.log").open("w")
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    try:
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"mlflow server exited early: {(root / 'server.log').read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("mlflow server did not answer /health within 180 s")
            time.sleep(0.5)
        yield url
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
        log.close()
