"""The architecture's import rules, checked: core never imports the benchmark or the baselines; the CLI starts light."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_the_core_package_never_imports_the_benchmark_or_the_baselines():
    offenders = {
        str(path.relative_to(ROOT)): sorted(_imports(path) & {"benchmark", "baselines"})
        for path in (ROOT / "clue_ai").rglob("*.py")
        if "cli" not in path.relative_to(ROOT / "clue_ai").parts
    }
    assert {k: v for k, v in offenders.items() if v} == {}


def test_the_executor_and_the_renderer_do_not_import_each_other():
    execute = _imports_from(ROOT / "benchmark" / "execute.py")
    renderers = set().union(*(_imports_from(p) for p in (ROOT / "benchmark" / "render").glob("*.py")))
    assert not any(m.startswith("benchmark.render") for m in execute)
    assert "benchmark.execute" not in renderers and "benchmark.runner" not in renderers


def _imports_from(path: Path) -> set[str]:
    return {n.module for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom) and n.module}


def test_importing_the_cli_loads_no_heavy_library():
    code = "import clue_ai.cli, sys; print(sorted({'torch','mlflow','optuna','pybullet','librosa'} & set(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert result.stdout.strip() == "[]"


def test_importing_the_simulator_prints_nothing():
    """pybullet's C library prints its build time on import; clue_ai.sim keeps it off the console."""
    code = "import clue_ai.sim.world, clue_ai.sim"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert (result.stdout, result.stderr) == ("", "")
