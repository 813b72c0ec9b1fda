"""``clue-ai methods``: the registered identification methods and their parameters.

Everything shown comes from the entry-point group ``clue_ai.methods`` and each method's
``Params`` model, so a plugin installed from outside appears here exactly like a built-in one. An
entry point that fails to load, or whose name another package registers too, is listed with its
error instead of hiding the others.
"""

from __future__ import annotations

import inspect
import json
from typing import Any

import click
from pydantic_core import to_jsonable_python
from rich.table import Table
from rich.text import Text

from clue_ai.cli.common import state
from clue_ai.errors import ConfigError
from clue_ai.methods import Method, describe_params, get_method
from clue_ai.methods.registry import GROUP, registrations


def method_info(name: str) -> dict[str, Any]:
    """Name, summary, documentation and parameters of one registered method (JSON-ready)."""
    return _info(get_method(name))


def _info(cls: type[Method]) -> dict[str, Any]:
    doc = inspect.getdoc(cls) or ""
    return {
        "name": cls.name,
        "class": f"{cls.__module__}:{cls.__qualname__}",
        "summary": doc.split("\n\n", 1)[0].replace("\n", " "),
        "doc": doc,
        "params": [
            {"name": n, "type": t, "default": to_jsonable_python(d, fallback=repr), "description": desc}
            for n, t, d, desc in describe_params(cls.Params)
        ],
    }


def _params_table(info: dict[str, Any], title: str | None = None) -> Table:
    table = Table("parameter", "type", "default", "description", title=title)
    for param in info["params"]:
        cells = (param["name"], param["type"], json.dumps(param["default"]), param["description"])
        table.add_row(*(Text(cell) for cell in cells))  # Text: "list[str]" is not rich markup
    return table


def _all_methods() -> list[dict[str, Any]]:
    """Every registered entry point's info; a broken one carries its error (and target) instead of parameters."""
    infos = []
    for entry in registrations():
        try:
            infos.append(_info(entry.load()))
        except ConfigError as error:
            infos.append({"name": entry.name, "entry_point": entry.value, "error": str(error)})
    return infos


@click.group("methods")
def methods_group() -> None:
    """List the registered identification methods (built-in and plugins) and their parameters."""


@methods_group.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print the methods and their parameters as JSON.")
def list_methods(as_json: bool) -> None:
    """Every method registered under the ``clue_ai.methods`` entry-point group, with its parameters."""
    infos = _all_methods()
    out = state().out
    if as_json:
        out.print(json.dumps(infos, indent=2), markup=False)
        return
    if not infos:
        out.print(f"no methods registered (entry-point group {GROUP!r})", markup=False)
        return
    for info in infos:
        if "error" in info:
            out.print(Text(f"{info['name']}: {info['error']}", style="bold red"))
            continue
        out.print(Text.assemble((info["name"], "bold"), f": {info['summary']}"))
        out.print(_params_table(info, title=info["class"]))


@methods_group.command("show")
@click.argument("name")
@click.option("--json", "as_json", is_flag=True, help="Print the method's description as JSON.")
def show_method(name: str, as_json: bool) -> None:
    """Documentation and parameters of the method NAME."""
    info = method_info(name)
    out = state().out
    if as_json:
        out.print(json.dumps(info, indent=2), markup=False)
        return
    out.print(Text.assemble((info["name"], "bold"), f"  ({info['class']})"))
    out.print(info["doc"], markup=False)
    out.print(_params_table(info))
