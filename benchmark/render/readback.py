"""What ``bench render`` wrote into a report folder, read back: its identity and its tables' comparisons and rows.

Only the folder is read (its ``tables/*.csv`` and ``report.json``, or the index's header for reports older than
it), never MLflow, so reports from different machines, stores and commits can be set side by side:
:mod:`benchmark.render.agreement` compares two, :mod:`benchmark.render.pooling` pools independent draws.
"""

from __future__ import annotations

import json
import math
import re
import string
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import pandas as pd
from scipy import stats

from benchmark.render.stats import ALPHA, standard_error_of
from clue_ai.errors import ConfigError

RESOLVED = {"better", "worse"}
TESTED = RESOLVED | {"not resolved"}  # RowStats.verdict's values for a row compared with its reference
COMPARISON_COLUMNS = ["variant", "metric", "delta", "mde", "se", "se_episodes", "verdict"]  # one table's (verdicts)
ROW_COLUMNS = ["variant", "metric", "value", "se", "reference"]  # one table's rows' own values (row_values)
_DELTA = re.compile(r"^delta_(?P<metric>.+)_vs_reference$")
_HEADER = {
    "profile": re.compile(r"profile `([^`]+)`"),
    "commit": re.compile(r"commit `([^`]+)`"),
    "device": re.compile(r"device (.+?)\.(?:\s|$)"),
    "fingerprints": re.compile(r"dataset fingerprint\(s\): (.+)$", re.MULTILINE),
}


@dataclass(frozen=True)
class ReportIdentity:
    """What a report says it came from, so a comparison says which runs it set side by side: its ``report.json``
    where render wrote one, else its index's header (reports rendered before report.json existed)."""

    folder: Path
    profile: str
    commit: str
    device: str
    fingerprints: str
    plans: frozenset[str] = frozenset()  # the simulated datasets' episode plans (generator, seed, counts), if known


def report_identity(folder: Path) -> ReportIdentity:
    summary = folder / "report.json"
    if summary.is_file():
        return _from_summary(folder, summary)
    index = folder / "README.md"
    text = index.read_text(encoding="utf-8") if index.is_file() else ""
    found = {key: (m.group(1).strip() if (m := pattern.search(text)) else "?") for key, pattern in _HEADER.items()}
    return ReportIdentity(folder=folder, **found)


def _from_summary(folder: Path, summary: Path) -> ReportIdentity:
    try:
        data = json.loads(summary.read_text(encoding="utf-8"))
        plans = {
            json.dumps({key: d["provenance"].get(key) for key in ("generator", "seed", "counts")}, sort_keys=True)
            for d in data["datasets"]
            if d.get("provenance")
        }
        return ReportIdentity(
            folder=folder,
            profile=str(data["profile"]),
            commit=str(data["commit"])[:12],
            device=", ".join(data["devices"]) or "?",
            fingerprints=", ".join(f"`{f}`" for f in data["fingerprints"]) or "none",
            plans=frozenset(plans),
        )
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, AttributeError) as error:
        problem = f"{type(error).__name__}: {error}"
        raise ConfigError(f"{summary}: not a report.json that bench render wrote ({problem})") from None


def tables(folder: Path) -> dict[str, Path]:
    if not folder.is_dir():
        raise ConfigError(f"{folder}: not a report folder (bench render writes one)")
    tables = {path.stem: path for path in sorted((folder / "tables").glob("*.csv"))}
    if not tables:
        raise ConfigError(f"{folder / 'tables'}: no table CSVs; is {folder} a folder that bench render wrote?")
    return tables


def verdicts(path: Path) -> pd.DataFrame:
    """One table CSV's paired comparisons: variant, metric, delta, mde, se (points) and verdict, one row each."""
    table, metrics = _read_table(path)
    rows = []
    for metric in metrics:
        verdict, p = (_column(table, name, metric) for name in ("verdict", "p_value"))
        missing = [c for c in (verdict, p, f"mde_{metric}") if c not in table.columns]
        if missing:
            raise ConfigError(f"{path}: column(s) {missing} missing beside delta_{metric}_vs_reference")
        family_alpha = ALPHA / max(1, int((table[p] != "").sum()))  # the level the table sized its MDEs at
        for _, row in table.iterrows():
            mde = _number(row[f"mde_{metric}"], path, metric)
            rows.append(
                {
                    "variant": row["variant"],
                    "metric": metric,
                    "delta": _number(row[f"delta_{metric}_vs_reference"], path, metric),
                    "mde": mde,
                    "se": standard_error_of(mde, family_alpha),
                    # rendered before the SE over episodes existed: none
                    "se_episodes": _number(row.get(f"se_episodes_{metric}", ""), path, metric),
                    "verdict": str(row[verdict]) or "not tested",
                }
            )
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)


def _read_table(path: Path) -> tuple[pd.DataFrame, list[str]]:
    """A table CSV and its tested metrics (those with a ``delta_<metric>_vs_reference`` column)."""
    try:
        table = pd.read_csv(path, dtype={"variant": str}, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not a readable table CSV ({error})") from None
    metrics = [m.group("metric") for column in table.columns if (m := _DELTA.match(column))]
    if "variant" not in table.columns or not metrics:
        raise ConfigError(f"{path}: no 'variant' and 'delta_<metric>_vs_reference' columns; not a bench table")
    return table, metrics


def row_values(path: Path) -> pd.DataFrame:
    """One table CSV's rows' own pooled values: variant, metric, value and se (points; the SE read from the row's
    95 % bootstrap CI as ``(high - low) / (2 z_0.975)``), and whether the row is its table's reference."""
    table, metrics = _read_table(path)
    z = stats.norm.ppf(1 - ALPHA / 2)
    rows = []
    for metric in metrics:
        columns = [f"{metric}_pooled", f"{metric}_ci_low", f"{metric}_ci_high"]
        if missing := [c for c in columns if c not in table.columns]:
            raise ConfigError(f"{path}: column(s) {missing} missing beside delta_{metric}_vs_reference")
        for _, row in table.iterrows():
            value, low, high = (_number(row[c], path, metric) for c in columns)
            se, reference = (high - low) / (2 * z), row.get(_column(table, "verdict", metric)) == "reference"
            rows.append({"variant": row["variant"], "metric": metric, "value": value, "se": se, "reference": reference})
    return pd.DataFrame(rows, columns=ROW_COLUMNS)


def _column(table: pd.DataFrame, name: str, metric: str) -> str:
    """A per-metric column (``verdict_auroc``) where the table has several metrics, else the plain one."""
    return f"{name}_{metric}" if f"{name}_{metric}" in table.columns else name


def _number(cell: object, path: Path, metric: str) -> float:
    if cell == "":
        return math.nan
    try:
        return float(cell)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: {metric} value {cell!r} is not a number") from None


def labels(count: int) -> list[str]:
    """The reports' column suffixes, in the order given: ``a``, ``b``, ``c``, … (``A``, ``B``, … on the pages)."""
    if count > len(string.ascii_lowercase):
        raise ConfigError(f"{count} reports: at most {len(string.ascii_lowercase)} can be set side by side")
    return list(string.ascii_lowercase[:count])


def side_by_side(folders: Sequence[Path], read: Callable[[Path], pd.DataFrame], columns: list[str]) -> pd.DataFrame:
    """``read`` of every table any report holds, merged on (variant, metric) with the reports' :func:`labels` as
    column suffixes (``delta_a``, ``delta_b``, …); a table or row a report lacks is NaN on its side."""
    found = [tables(folder) for folder in folders]
    absent = pd.DataFrame(columns=columns)
    keys = ["variant", "metric"]
    frames = []
    for name in sorted(set().union(*found)):
        merged = None
        for label, held in zip(labels(len(folders)), found, strict=True):
            frame = read(held[name]) if name in held else absent
            frame = frame.rename(columns={c: f"{c}_{label}" for c in frame.columns if c not in keys})
            merged = frame if merged is None else pd.merge(merged, frame, on=keys, how="outer", sort=False)
        merged.insert(0, "table", name)
        frames.append(merged)
    out = pd.concat(frames, ignore_index=True)
    numbers = [
        f"{column}_{label}"
        for column in columns
        if column not in ("variant", "metric", "verdict", "reference")
        for label in labels(len(folders))
    ]
    out[numbers] = out[numbers].astype(float)  # a table one report lacks leaves object columns
    return out


def comparisons(folders: Sequence[Path]) -> pd.DataFrame:
    """Every paired comparison any of the reports holds (:func:`verdicts` side by side; ``absent`` where a report
    lacks it), without the reference rows, and once each: a table built from another's runs (``time_elapsed``
    re-tabulates ``feature_extraction``'s) repeats its comparisons with the same numbers in every report, and
    is kept under the first table by name."""
    names = labels(len(folders))
    out = side_by_side(folders, verdicts, COMPARISON_COLUMNS)
    verdict = [f"verdict_{name}" for name in names]
    out[verdict] = out[verdict].fillna("absent")
    out = out[~(out[verdict] == "reference").any(axis=1)]
    same = ["variant", "metric", *(f"{c}_{name}" for c in ("delta", "verdict") for name in names)]
    return out.drop_duplicates(subset=same).reset_index(drop=True)


def refuse_one_dataset(identities: Sequence[ReportIdentity]) -> None:
    """Refuse to pool reports two of which share a dataset or an episode plan: not independent draws."""
    for a, b in combinations(identities, 2):
        if a.fingerprints != "?" and a.fingerprints == b.fingerprints:
            raise ConfigError(
                f"{a.folder} and {b.folder} come from one dataset ({a.fingerprints}): pooling their tests would count "
                "its episodes twice; pool reports of independent draws (different dataset seeds)"
            )
        if shared := a.plans & b.plans:
            raise ConfigError(
                f"{a.folder} and {b.folder} were simulated from one episode plan ({sorted(shared)[0]}): the same "
                "scenes and splits on two machines are not independent draws; pool reports of different dataset seeds"
            )
