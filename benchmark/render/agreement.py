"""Do two reports agree? Every paired verdict of one report beside the same comparison's in another.

A difference resolved on one machine kind or one dataset draw, and not on another, is a result for that draw,
not yet a finding (docs/benchmark.md). This reads only what ``bench render`` wrote into each report folder (its
``tables/*.csv`` and the index's header), never MLflow, so reports from different machines, stores and commits
can be set side by side: the committed AMX ``reports/standard/`` against an AVX2 run, a second dataset draw
against the first.

Each comparison (table, row, metric) gets one of :data:`AGREEMENTS`: ``replicated`` (resolved the same way in
both), ``contradicted`` (resolved in opposite directions), ``A only`` / ``B only`` (resolved in one report, not in
the other; the other's difference has the same sign unless it says ``opposite sign``), ``neither`` (resolved in
neither) or ``not comparable`` (missing or untested in one of them).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from clue_ai.errors import ConfigError

RESOLVED = {"better", "worse"}
TESTED = RESOLVED | {"not resolved"}  # RowStats.verdict's values for a row compared with its reference
_COLUMNS = ["variant", "metric", "delta", "mde", "verdict"]  # one table's comparisons, as verdicts() returns them
AGREEMENTS = ("replicated", "contradicted", "A only", "B only", "neither", "not comparable")
_SAME_COMPARISON = ["variant", "metric", "delta_a", "verdict_a", "delta_b", "verdict_b"]
_DELTA = re.compile(r"^delta_(?P<metric>.+)_vs_reference$")
_HEADER = {
    "profile": re.compile(r"profile `([^`]+)`"),
    "commit": re.compile(r"commit `([^`]+)`"),
    "device": re.compile(r"device (.+?)\.(?:\s|$)"),
    "fingerprints": re.compile(r"dataset fingerprint\(s\): (.+)$", re.MULTILINE),
}


@dataclass(frozen=True)
class ReportIdentity:
    """What a report says it came from (its index's header), so a comparison says which runs it set side by side."""

    folder: Path
    profile: str
    commit: str
    device: str
    fingerprints: str


def report_identity(folder: Path) -> ReportIdentity:
    index = folder / "README.md"
    text = index.read_text(encoding="utf-8") if index.is_file() else ""
    found = {key: (m.group(1).strip() if (m := pattern.search(text)) else "?") for key, pattern in _HEADER.items()}
    return ReportIdentity(folder=folder, **found)


def _tables(folder: Path) -> dict[str, Path]:
    if not folder.is_dir():
        raise ConfigError(f"{folder}: not a report folder (bench render writes one)")
    tables = {path.stem: path for path in sorted((folder / "tables").glob("*.csv"))}
    if not tables:
        raise ConfigError(f"{folder / 'tables'}: no table CSVs; is {folder} a folder that bench render wrote?")
    return tables


def verdicts(path: Path) -> pd.DataFrame:
    """One table CSV's paired comparisons: variant, metric, delta, mde (points) and verdict, one row each."""
    try:
        table = pd.read_csv(path, dtype={"variant": str}, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not a readable table CSV ({error})") from None
    metrics = [m.group("metric") for column in table.columns if (m := _DELTA.match(column))]
    if "variant" not in table.columns or not metrics:
        raise ConfigError(f"{path}: no 'variant' and 'delta_<metric>_vs_reference' columns; not a bench table")
    rows = []
    for metric in metrics:
        verdict = f"verdict_{metric}" if f"verdict_{metric}" in table.columns else "verdict"
        missing = [c for c in (verdict, f"mde_{metric}") if c not in table.columns]
        if missing:
            raise ConfigError(f"{path}: column(s) {missing} missing beside delta_{metric}_vs_reference")
        for _, row in table.iterrows():
            rows.append(
                {
                    "variant": row["variant"],
                    "metric": metric,
                    "delta": _number(row[f"delta_{metric}_vs_reference"], path, metric),
                    "mde": _number(row[f"mde_{metric}"], path, metric),
                    "verdict": str(row[verdict]) or "not tested",
                }
            )
    return pd.DataFrame(rows, columns=_COLUMNS)


def _number(cell: object, path: Path, metric: str) -> float:
    if cell == "":
        return math.nan
    try:
        return float(cell)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: {metric} value {cell!r} is not a number") from None


def agreement(verdict_a: str, delta_a: float, verdict_b: str, delta_b: float) -> str:
    """How two reports' verdicts on one comparison relate (module docstring)."""
    a, b = verdict_a in RESOLVED, verdict_b in RESOLVED
    if a and b:
        return "replicated" if verdict_a == verdict_b else "contradicted"
    if verdict_a not in TESTED or verdict_b not in TESTED:
        return "not comparable"
    if not (a or b):
        return "neither"
    resolved, other = (delta_a, delta_b) if a else (delta_b, delta_a)
    side = "A only" if a else "B only"
    return side if math.copysign(1, resolved) == math.copysign(1, other) else f"{side}, opposite sign"


def compare_reports(a: Path, b: Path) -> pd.DataFrame:
    """Every comparison of the tables both reports hold (and, as not comparable, those only one holds).

    A comparison another table already holds with the same numbers in both reports (the same runs, as
    ``time_elapsed`` re-tabulates ``feature_extraction``'s) is kept once, under the first table by name.
    """
    tables_a, tables_b = _tables(a), _tables(b)
    absent = pd.DataFrame(columns=_COLUMNS)  # a table only the other report holds
    frames = []
    for name in sorted(set(tables_a) | set(tables_b)):
        merged = pd.merge(
            verdicts(tables_a[name]) if name in tables_a else absent,
            verdicts(tables_b[name]) if name in tables_b else absent,
            on=["variant", "metric"],
            how="outer",
            suffixes=("_a", "_b"),
            sort=False,
        )
        merged.insert(0, "table", name)
        frames.append(merged)
    out = pd.concat(frames, ignore_index=True)
    out[["verdict_a", "verdict_b"]] = out[["verdict_a", "verdict_b"]].fillna("absent")
    out = out[(out.verdict_a != "reference") & (out.verdict_b != "reference")]
    # a table built from another's runs (time_elapsed from feature_extraction's) repeats its comparisons: once each
    out = out.drop_duplicates(subset=_SAME_COMPARISON).reset_index(drop=True)
    out["agreement"] = [agreement(r.verdict_a, r.delta_a, r.verdict_b, r.delta_b) for r in out.itertuples(index=False)]
    return out


def _points(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:+.1f}"


def _mde(value: float) -> str:
    return "" if math.isnan(value) else f" (MDE {value:.1f})"


def to_markdown(comparison: pd.DataFrame, a: ReportIdentity, b: ReportIdentity) -> str:
    """The comparison as a Markdown page: which runs, a count per agreement, then every comparison."""
    lines = ["# Do two reports agree?", ""]
    for key, ident in (("A", a), ("B", b)):
        lines.append(
            f"- **{key}**: `{ident.folder}`: profile `{ident.profile}`, commit `{ident.commit}`, "
            f"device {ident.device}; dataset {ident.fingerprints}"
        )
    counts = comparison["agreement"].str.replace(", opposite sign", "", regex=False).value_counts()
    lines += [
        "",
        "Each row is one paired comparison against its table's reference row (Δ in points, the verdict with "
        "its MDE where not resolved). Replicated: resolved the same way in both; A only / B only: resolved in "
        "one report alone (a result of that draw or machine, not yet a finding); contradicted: resolved both "
        "ways.",
        "",
        "Counts: " + ", ".join(f"{name} {int(counts.get(name, 0))}" for name in AGREEMENTS) + ".",
        "",
        "| table | row | metric | Δ A | A | Δ B | B | agreement |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in comparison.itertuples(index=False):
        mde_a = _mde(r.mde_a) if r.verdict_a == "not resolved" else ""
        mde_b = _mde(r.mde_b) if r.verdict_b == "not resolved" else ""
        lines.append(
            f"| {r.table} | {r.variant} | {r.metric} | {_points(r.delta_a)} | {r.verdict_a}{mde_a} | "
            f"{_points(r.delta_b)} | {r.verdict_b}{mde_b} | {r.agreement} |"
        )
    return "\n".join(lines) + "\n"


def write_comparison(a: Path, b: Path, out: Path | None) -> str:
    """Compare reports ``a`` and ``b``; write ``out`` (Markdown) and its CSV twin when given; return the Markdown."""
    comparison = compare_reports(a, b)
    text = to_markdown(comparison, report_identity(a), report_identity(b))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
        comparison.to_csv(out.with_suffix(".csv"), index=False, float_format="%.4f")
    return text
