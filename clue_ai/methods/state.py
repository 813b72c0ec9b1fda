"""A fitted method's state as data: arrays in ``state.npz`` (read with ``allow_pickle=False``) and the rest
in ``state.json``, so that loading a model someone shared runs no code.

A state is a mapping whose values are NumPy arrays (or scalars), JSON values (None, bools, numbers,
strings) and lists or string-keyed mappings of those. :func:`write_state` replaces each array by a
``{"$array": name}`` reference into the ``.npz``; :func:`read_state` puts them back. Helpers turn the
objects the built-in methods hold — torch modules, scikit-learn and hmmlearn estimators — into such
mappings and back.
"""

from __future__ import annotations

import json
import os
import uuid
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from clue_ai import atomic
from clue_ai.errors import ConfigError

STATE_ARRAYS = "state.npz"
STATE_JSON = "state.json"
ARRAY_KEY = "$array"
SCALAR_KEY = "$scalar"


def _encode(value: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    if isinstance(value, np.ndarray | np.generic):
        array = np.asarray(value)
        if array.dtype.hasobject:
            raise ConfigError(f"{where}: an object array cannot be saved as data; store its items instead")
        name = f"a{len(arrays)}"
        arrays[name] = array
        return {ARRAY_KEY: name, SCALAR_KEY: True} if isinstance(value, np.generic) else {ARRAY_KEY: name}
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return [_encode(item, arrays, f"{where}[{i}]") for i, item in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str) or key.startswith("$"):
                raise ConfigError(f"{where}: state keys must be strings not starting with '$', got {key!r}")
            out[key] = _encode(item, arrays, f"{where}.{key}")
        return out
    raise ConfigError(
        f"{where}: a {type(value).__name__} is not data (arrays, numbers, strings, lists, mappings); "
        "give the method _state()/_from_state() that store it by its arrays"
    )


def _decode(value: Any, arrays: Mapping[str, np.ndarray], where: str) -> Any:
    if isinstance(value, list):
        return [_decode(item, arrays, where) for item in value]
    if not isinstance(value, dict):
        return value
    if ARRAY_KEY in value:
        name = value[ARRAY_KEY]
        if name not in arrays:
            raise ConfigError(f"{where}: refers to an array {name!r} that {STATE_ARRAYS} does not hold")
        return arrays[name][()] if value.get(SCALAR_KEY) else arrays[name]
    return {key: _decode(item, arrays, where) for key, item in value.items()}


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON atomically; replacing the name, so a symlink there is replaced, not followed."""
    atomic.write_text(path, json.dumps(data, indent=2, default=str))


def write_state(folder: Path, state: Mapping[str, Any]) -> None:
    """Write ``state`` as ``state.npz`` + ``state.json`` in ``folder``, each atomically."""
    arrays: dict[str, np.ndarray] = {}
    encoded = _encode(dict(state), arrays, "state")
    tmp = folder / f".{STATE_ARRAYS}.{uuid.uuid4().hex}.tmp"
    with tmp.open("wb") as handle:
        np.savez(handle, **arrays)
    os.replace(tmp, folder / STATE_ARRAYS)
    write_json(folder / STATE_JSON, encoded)


def read_state(folder: Path) -> dict[str, Any]:
    """The state written by :func:`write_state`; a damaged or foreign file is one ``ConfigError`` naming it."""
    arrays_path, json_path = folder / STATE_ARRAYS, folder / STATE_JSON
    for path in (arrays_path, json_path):
        if not path.is_file():
            raise ConfigError(f"{folder} is not a saved model folder: {path.name} is missing")
    try:
        encoded = json.loads(json_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ConfigError(f"{json_path}: invalid JSON ({error})") from None
    if not isinstance(encoded, dict):
        raise ConfigError(f"{json_path}: not a model state (expected a JSON object)")
    if not zipfile.is_zipfile(arrays_path):  # np.load would read it as a pickle and suggest allow_pickle
        raise ConfigError(f"{arrays_path}: not a NumPy .npz archive (damaged, or not written by clue-ai)")
    try:
        with np.load(arrays_path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise ConfigError(f"{arrays_path}: cannot read the model's arrays ({type(error).__name__}: {error})") from None
    return _decode(encoded, arrays, str(json_path))


# -- the objects the built-in methods hold ------------------------------------------------------


def module_state(module: Any) -> dict[str, np.ndarray]:
    """A torch module's parameters and buffers as float32/int arrays on the CPU (bf16 widened exactly)."""
    import torch

    out = {}
    for key, tensor in module.state_dict().items():
        tensor = tensor.detach().cpu()
        out[key] = (tensor.float() if tensor.dtype == torch.bfloat16 else tensor).numpy()
    return out


def load_module_state(module: Any, arrays: Mapping[str, np.ndarray], where: str) -> Any:
    """``module`` with the arrays of :func:`module_state` loaded (strictly: every key, every shape)."""
    import torch

    try:
        module.load_state_dict({key: torch.from_numpy(np.array(value)) for key, value in arrays.items()})
    except (RuntimeError, TypeError) as error:
        first = str(error).strip().splitlines()[0]
        raise ConfigError(f"{where}: the saved network does not fit its description ({first})") from None
    return module


def estimator_state(estimator: Any, fitted: Iterable[str]) -> dict[str, Any]:
    """A scikit-learn-style estimator as its constructor parameters and its ``fitted`` attributes."""
    return {
        "params": estimator.get_params(deep=False),
        "fitted": {name: getattr(estimator, name) for name in fitted},
    }


def rebuild_estimator(cls: type, state: Mapping[str, Any], where: str) -> Any:
    """The estimator of :func:`estimator_state`: built from its parameters, its fitted attributes set."""
    try:
        estimator = cls(**state["params"])
        for name, value in state["fitted"].items():
            setattr(estimator, name, value)
    except (KeyError, TypeError, ValueError) as error:
        raise ConfigError(f"{where}: cannot rebuild the {cls.__name__} ({type(error).__name__}: {error})") from None
    return estimator
