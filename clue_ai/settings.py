"""Where things live by default, and settings objects whose fields declare their own command-line options.

A command's options and the settings object it fills are declared once: each field of a settings
dataclass carries its help text (and click type) in its metadata, and :func:`cli_options` turns
the fields into click options with the same names and defaults. This module imports nothing
heavy, so ``clue-ai --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import yaml

DEFAULT_TEST_SIZE = 0.2
"""The paper's 80/20 split: the test fraction wherever none is given (specs, the CLI, tuning, the pipeline)."""
DEFAULT_DB = "mlflow.db"
DEFAULT_ARTIFACTS = "mlartifacts"


def resolve_tracking_uri(uri: str | None, workdir: Path | str = ".") -> str:
    """``uri`` if given, else an absolute ``sqlite:///`` URI of ``mlflow.db`` in ``workdir``."""
    if uri:
        return uri
    return f"sqlite:///{(Path(workdir) / DEFAULT_DB).resolve()}"


def sqlite_path(url: str) -> Path | None:
    """The database file of a ``sqlite:///`` URL; None for any other store (or an in-memory database)."""
    if not url.startswith("sqlite:///") or url.removeprefix("sqlite:///") in ("", ":memory:"):
        return None
    return Path(url.removeprefix("sqlite:///")).resolve()


def default_cache_dir() -> Path:
    """``$CLUE_AI_CACHE`` or ``./cache/features``."""
    return Path(os.environ.get("CLUE_AI_CACHE") or Path("cache") / "features")


def default_device() -> str:
    """``cuda`` when a GPU is present, CPU otherwise."""
    import torch  # only when a device is actually chosen

    return "cuda" if torch.cuda.is_available() else "cpu"


def check_device(device: str) -> None:
    """A :class:`~clue_ai.errors.ConfigError` for a device torch does not know, or a GPU this machine lacks: said
    once, before any run, not by every run that fails on it. ``cpu`` needs no torch import."""
    if device == "cpu":
        return
    import torch

    from clue_ai.errors import ConfigError

    try:
        parsed = torch.device(device)
    except RuntimeError:
        raise ConfigError(f"--device {device!r} is not a torch device (cpu, cuda, cuda:N, ...)") from None
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {device!r}: torch sees no CUDA GPU on this machine")
    if parsed.type == "cuda" and parsed.index is not None and parsed.index >= torch.cuda.device_count():
        raise ConfigError(f"--device {device!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")


def setting(default: Any = dataclasses.MISSING, *, help: str, factory: Callable[[], Any] | None = None,
            type: Any = None, flag: str | None = None, hidden: bool = False,
            multiple: bool = False) -> Any:  # fmt: skip
    """A settings field that is also a command-line option (``--field-name`` unless ``flag`` says otherwise).

    ``factory`` defaults are resolved when the settings object is made, so a CLI option left out
    gets the same value as the dataclass (its help names the factory's documented default). A ``multiple``
    option may be given several times; the field holds a tuple of the values.
    """
    metadata = {"help": help, "type": type, "flag": flag, "hidden": hidden, "multiple": multiple}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def read_yaml(path: Path, what: str) -> Any:
    """The YAML document in ``path`` (a ``what``: "spec file", "profile file", ...); anything that keeps it from
    being read is a one-line :class:`~clue_ai.errors.ConfigError` naming the file, not a library's traceback."""
    from clue_ai.errors import ConfigError

    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a folder, not a {what}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file, so not a {what}") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the {what} ({error.strerror})") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: invalid YAML in the {what}: {' '.join(str(error).split())}") from None


def parse_assignment(item: str) -> tuple[str, Any]:
    """A ``--set KEY=VALUE`` option's key and its value read as YAML (a scalar or a flow list/mapping); a
    :class:`~clue_ai.errors.ConfigError` naming the option otherwise."""
    from clue_ai.errors import ConfigError

    key, sep, text = item.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
    try:
        return key, yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f"--set {item!r}: value is not valid YAML ({error})") from None


def cli_options(settings_type: type, *names: str) -> Callable[[Callable], Callable]:
    """Click options for the named fields of ``settings_type`` (all with metadata, in order, if none named).

    A field with a factory default becomes an option whose default is None (= the factory's value);
    :func:`from_cli` drops such Nones before building the settings object.
    """
    fields = {f.name: f for f in dataclasses.fields(settings_type) if "help" in f.metadata}
    chosen = [fields[n] for n in names] if names else list(fields.values())

    def decorate(command: Callable) -> Callable:
        for f in reversed(chosen):
            meta = f.metadata
            flag = meta["flag"] or "--" + f.name.replace("_", "-")
            has_default = f.default is not dataclasses.MISSING
            default = f.default if has_default else None
            required = not has_default and f.default_factory is dataclasses.MISSING
            kwargs: dict[str, Any] = {"help": meta["help"], "hidden": meta["hidden"], "required": required}
            if isinstance(default, bool):
                flags = f"{flag}/--no-{flag[2:]}"
                command = click.option(flags, f.name, default=default, show_default=True, **kwargs)(command)
                continue
            if meta["type"] is not None:
                kwargs["type"] = meta["type"]
            if meta.get("multiple"):
                kwargs["multiple"] = True
            if not required:  # click >= 8.2 takes an explicit default=None as a default and skips the required check
                kwargs["default"] = default
            show = has_default and not meta.get("multiple")
            command = click.option(flag, f.name, show_default=show, **kwargs)(command)
        return command

    return decorate


def from_cli(settings_type: type, values: dict[str, Any], **extra: Any) -> Any:
    """The settings object from parsed options (Nones of factory-default fields dropped) plus ``extra``."""
    factory_fields = {f.name for f in dataclasses.fields(settings_type) if f.default_factory is not dataclasses.MISSING}
    given = {k: v for k, v in values.items() if not (v is None and k in factory_fields)}
    return settings_type(**given, **extra)


@dataclass(kw_only=True)
class Resources:
    """What every running command uses: the feature store, pretrained weights, the device and MLflow."""

    cache_dir: Path = setting(
        factory=default_cache_dir,
        help="Feature store (default: $CLUE_AI_CACHE or ./cache/features).",
        type=click.Path(path_type=Path),
    )
    weights_dir: Path | None = setting(
        None,
        help="Folder of torchvision checkpoints (torchvision's file names), searched before the torch hub cache.",
        type=click.Path(file_okay=False, path_type=Path),
    )
    device: str = setting(factory=default_device, help="torch device (default: cuda if present, else cpu).")
    tracking_uri: str | None = setting(None, help="MLflow tracking URI (default: sqlite ./mlflow.db).")

    def __post_init__(self) -> None:
        check_device(self.device)
