"""What the suite sees on this machine, in one report: the facts behind ``clue-ai doctor``.

In the spirit of ``torch.utils.collect_env`` and ``mlflow doctor``: package versions, the device and
the fastest precision it supports, which backbone weights would be loaded (ImageNet from a weights
folder or the torch hub cache, or seeded random), where the feature store, MLflow store and datasets
live and how big they are, which methods are registered by which package, and whether a configured
MLflow server or Dask scheduler answers. Everything is a JSON-ready dict; :func:`problems` says what
is missing of what the user asked for, so the CLI can exit 1.
"""

from __future__ import annotations

import inspect
import os
import platform
import socket
import urllib.error
import urllib.request
from importlib import metadata
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from clue_ai.errors import ConfigError
from clue_ai.machine import cpu_info

PACKAGES = ("torch", "torchvision", "mlflow", "optuna", "pybullet", "librosa", "numpy", "scikit-learn", "clue-ai")


def versions() -> dict[str, str | None]:
    """Python and the installed versions of the packages the suite leans on (None: not installed)."""
    found: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def device_info() -> dict[str, Any]:
    """The device the suite uses (``default_device``) and the precision ``precision: auto`` resolves to there."""
    import torch

    from clue_ai.features.backbones import cpu_bf16_units, cxx_compiler, resolve_precision, resolve_trunk_mode
    from clue_ai.features.store import default_device

    device = default_device()
    cpu = cpu_info()
    info: dict[str, Any] = {
        "device": device,
        "torch_cuda_build": torch.version.cuda,  # a CUDA build of torch on a machine without a GPU is 3 GB unused
        "cpu": cpu.get("model name") or platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    precision = resolve_precision("auto", device)  # what the suite will run, not what the device could
    if device == "cuda":
        properties = torch.cuda.get_device_properties(0)
        info.update(
            gpu=properties.name,
            gpu_memory_gib=round(properties.total_memory / 2**30, 1),
            gpu_count=torch.cuda.device_count(),
            precision=precision,
            precision_reason="CUDA bf16 supported" if precision == "bf16" else "CUDA without bf16: fp32",
            trunk="eager",
            trunk_reason="trunk: auto runs eagerly on CUDA",
        )
        return info
    info["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    units = cpu_bf16_units()
    reason = f"CPU with {', '.join(units)} (oneDNN)" if units else "no native bf16 on this CPU (amx_bf16/avx512_bf16)"
    info.update(precision=precision, precision_reason=reason)
    trunk = resolve_trunk_mode("auto", device)
    reason = f"torch.compile with {cxx_compiler()}" if trunk == "compiled" else "no C++ compiler for torch.compile"
    info.update(trunk=trunk, trunk_reason=reason)
    return info


def backbone_weights(weights_dir: Path | None = None) -> list[dict[str, Any]]:
    """For each backbone: the ImageNet checkpoint found (and where: weights dir, torch hub cache or the wheel it
    installs with), or that random weights will be used."""
    from clue_ai.features.backbones import (
        BACKBONES,
        file_sha256,
        find_imagenet_checkpoint,
        hash_prefix,
        hub_checkpoint,
        imagenet_file_name,
    )

    rows = []
    for name in BACKBONES:
        looked = [Path(weights_dir).expanduser() / imagenet_file_name(name)] if weights_dir is not None else []
        row: dict[str, Any] = {"backbone": name, "looked_for": [str(p) for p in [*looked, hub_checkpoint(name)]]}
        try:
            found = find_imagenet_checkpoint(name, weights_dir)
        except ConfigError as error:
            rows.append({**row, "weights": "error", "error": str(error)})
            continue
        if found is None:
            rows.append({**row, "weights": "random"})
            continue
        source = "torch hub cache" if found.source == "hub" else found.source
        row.update(weights="found", path=str(found.path), source=source)
        if found.source == "hub":  # the hub file is used as found (other files are verified): is it torchvision's?
            row["matches_torchvision_hash"] = file_sha256(found.path).startswith(hash_prefix(found.path))
        rows.append(row)
    return rows


def folder_size(path: Path) -> tuple[int, int]:
    """(bytes, files) under ``path``; (0, 0) when it does not exist. Links and unreadable folders are skipped."""
    total = count = 0
    stack = [path]
    while stack:
        try:
            entries = list(os.scandir(stack.pop()))
        except (FileNotFoundError, NotADirectoryError, PermissionError):
            continue
        for entry in entries:
            if entry.is_dir(follow_symlinks=False):
                stack.append(Path(entry.path))
            elif entry.is_file(follow_symlinks=False):
                total += entry.stat(follow_symlinks=False).st_size
                count += 1
    return total, count


def _location(path: Path, **extra: Any) -> dict[str, Any]:
    size, files = folder_size(path) if path.is_dir() else ((path.stat().st_size, 1) if path.is_file() else (0, 0))
    return {"path": str(path.resolve()), "exists": path.exists(), "bytes": size, "files": files, **extra}


def locations(features_dir: Path | None, data_dir: Path, tracking_uri: str | None) -> dict[str, Any]:
    """Where the suite reads and writes by default (or as given), with sizes."""
    from clue_ai.features.store import default_cache_dir
    from clue_ai.settings import DEFAULT_ARTIFACTS, resolve_tracking_uri, sqlite_path

    features = features_dir or default_cache_dir()
    source = "given" if features_dir else ("$CLUE_AI_CACHE" if os.environ.get("CLUE_AI_CACHE") else "default")
    uri = resolve_tracking_uri(tracking_uri)
    scheme = urlsplit(uri).scheme
    if (database := sqlite_path(uri)) is not None:
        artifacts = _location(database.parent / DEFAULT_ARTIFACTS)
        tracking = {"uri": uri, "kind": "sqlite", **_location(database), "artifacts": artifacts}
    elif scheme in ("", "file"):  # MLflow's file store: a folder
        tracking = {"uri": uri, "kind": "file", **_location(Path(urlsplit(uri).path if scheme else uri))}
    else:
        tracking = {"uri": uri, "kind": "server" if scheme in ("http", "https") else scheme}
    datasets = sorted(p.parent.name for p in data_dir.glob("*/dataset.yaml")) if data_dir.is_dir() else []
    return {
        "feature_store": _location(features, source=source),
        "tracking": tracking,
        "data": _location(data_dir, datasets=datasets),
    }


def registered_methods() -> list[dict[str, Any]]:
    """Every entry point of the ``clue_ai.methods`` group: its target, the distribution that declares it, and
    whether it loads (a broken plugin, or a name two packages register, shows its error here rather than in
    the middle of a benchmark)."""
    from clue_ai.methods.registry import registrations

    rows = []
    for entry in registrations():
        row: dict[str, Any] = {
            "name": entry.name,
            "entry_point": entry.value,
            "distribution": entry.distribution,
            "version": entry.version,
        }
        try:
            cls = entry.load()
        except ConfigError as error:
            rows.append({**row, "loads": False, "error": str(error)})
            continue
        rows.append({**row, "loads": True, "file": inspect.getfile(cls)})
    return rows


def check_tracking_server(uri: str, timeout: float) -> dict[str, Any]:
    """GET ``URI/health`` (what ``mlflow server`` answers with "OK")."""
    url = uri.rstrip("/") + "/health"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return {"url": url, "reachable": response.status == 200, "detail": f"HTTP {response.status}"}
    except urllib.error.HTTPError as error:
        return {"url": url, "reachable": False, "detail": f"HTTP {error.code}"}
    except (OSError, ValueError) as error:
        return {"url": url, "reachable": False, "detail": str(getattr(error, "reason", error))}


def check_scheduler(address: str, timeout: float) -> dict[str, Any]:
    """A TCP connect to the Dask scheduler ``tcp://HOST:PORT`` (enough to tell a typo or a firewall)."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme != "tcp" or not parts.hostname or parts.port is None:
        return {"address": address, "reachable": False, "detail": "not a tcp://HOST:PORT address"}
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=timeout):
            return {"address": address, "reachable": True, "detail": "TCP connect ok"}
    except OSError as error:
        return {"address": address, "reachable": False, "detail": str(error)}


def services(tracking_uri: str | None, scheduler: str | None, timeout: float) -> dict[str, Any]:
    """Reachability of the configured MLflow server and Dask scheduler (None: none configured)."""
    server = tracking_uri if tracking_uri and urlsplit(tracking_uri).scheme in ("http", "https") else None
    return {
        "tracking_server": check_tracking_server(server, timeout) if server else None,
        "dask_scheduler": check_scheduler(scheduler, timeout) if scheduler else None,
    }


def collect(
    weights_dir: Path | None = None,
    features_dir: Path | None = None,
    data_dir: Path = Path("data"),
    tracking_uri: str | None = None,
    scheduler: str | None = None,
    timeout: float = 2.0,
) -> dict[str, Any]:
    """The whole report."""
    if weights_dir is not None and not Path(weights_dir).expanduser().is_dir():
        raise ConfigError(f"--weights-dir {weights_dir} is not a folder")
    return {
        "versions": versions(),
        "device": device_info(),
        "backbones": backbone_weights(weights_dir),
        "locations": locations(features_dir, data_dir, tracking_uri),
        "methods": registered_methods(),
        "services": services(tracking_uri, scheduler, timeout),
    }


TRACKING_STORES = ("sqlite", "file", "server", "postgresql", "mysql", "mssql", "databricks")
"""The stores MLflow can keep runs in, as :func:`locations` names their kinds (a database URL's ``+driver`` aside)."""


def problems(report: dict[str, Any], require_imagenet: bool = False, require_gpu: bool = False) -> list[str]:
    """What is broken, or missing of what was asked for: each a line for the user; empty when all is well."""
    found = [f"{row['backbone']}: {row['error']}" for row in report["backbones"] if row["weights"] == "error"]
    if require_imagenet:
        found += [
            f"{row['backbone']}: no ImageNet weights (looked for {' and '.join(row['looked_for'])})"
            for row in report["backbones"]
            if row["weights"] == "random"
        ]
    if require_gpu and report["device"]["device"] != "cuda":
        found.append("no CUDA GPU visible to torch")
    found += [
        f"method {row['name']} ({row['entry_point']}): {row['error']}" for row in report["methods"] if not row["loads"]
    ]
    for name, check in report["services"].items():
        if check is not None and not check["reachable"]:
            found.append(f"{name.replace('_', ' ')} {check.get('url') or check['address']}: {check['detail']}")
    if "locations" in report:  # a report of some sections only (a plugin check) has none
        tracking, data = report["locations"]["tracking"], report["locations"]["data"]
        if tracking["kind"].split("+")[0] not in TRACKING_STORES:
            found.append(f"tracking URI {tracking['uri']}: MLflow keeps no runs in a {tracking['kind']!r} store")
        if data["exists"] and not Path(data["path"]).is_dir():
            found.append(f"data folder {data['path']} is a file")
    return found
