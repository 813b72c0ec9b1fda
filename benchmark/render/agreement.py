"""Do two reports agree? Every paired verdict of one report beside the same comparison's in another.

A difference resolved on one machine kind or one dataset draw, and not on another, is a result for that draw,
not yet a finding (docs/benchmark.md). This reads only what ``bench render`` wrote into each report folder
(:mod:`benchmark.render.readback`), never MLflow, so reports from different machines, stores and commits can be
set side by side: the committed AMX ``reports/standard/`` against an AVX2 run, a second dataset draw against the
first.

Each comparison (table, row, metric) gets one of :data:`AGREEMENTS`: ``replicated`` (resolved the same way in
both), ``contradicted`` (resolved in opposite directions), ``A only`` / ``B only`` (resolved in one report, not in
the other; the other's difference has the same sign unless it says ``opposite sign``), ``neither`` (resolved in
neither) or ``not comparable`` (missing or untested in one of them).

Verdicts alone overstate disagreement: a true difference below the tests' MDE is resolved in some runs and not
in others. So each comparison also gets ``z_between``, the reports' difference in Δ in units of its
standard error (each report's SE is read back from its MDE column: :func:`benchmark.render.stats.standard_error_of`
at the level its table's Holm family sized it), with a two-sided p Holm-corrected over the page: a difference
*beyond noise* is one the reports' own sampling error does not explain. Reports of one episode plan (the same
dataset seed simulated on two machines) share their splits' episodes, which makes this check conservative.
A table's Δs share its reference row, so :func:`compare_rows` also sets the rows' own values side by side: which
row moved between the reports.

``pool=True`` combines the two reports' tests of each comparison as two independent measurements
(:func:`benchmark.render.pooling.pool_tests`, which pools any number of draws: ``bench pool``): pooled Δ, SE, p
Holm-corrected within each table's metric as the reports' were, MDE and verdict. Only for *independent* draws
(different dataset seeds): one dataset twice, or one episode plan (simulator, seed, counts in ``report.json``) on
two machines, is refused.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from benchmark.render.pooling import pool_tests
from benchmark.render.readback import (
    RESOLVED,
    ROW_COLUMNS,
    TESTED,
    ReportIdentity,
    comparisons,
    refuse_one_dataset,
    report_identity,
    row_values,
    side_by_side,
)
from benchmark.render.stats import ALPHA, holm
from clue_ai import atomic
from clue_ai.errors import ConfigError

AGREEMENTS = ("replicated", "contradicted", "A only", "B only", "neither", "not comparable")
ROWS_NAMED = 3  # the rows that moved most, named on the page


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


def compare_reports(a: Path, b: Path, pool: bool = False) -> pd.DataFrame:
    """Every comparison of the tables both reports hold (and, as not comparable, those only one holds), with the
    reports' difference in units of its standard error and, with ``pool``, the two tests combined (module docstring).

    A comparison another table already holds with the same numbers in both reports (the same runs, as
    ``time_elapsed`` re-tabulates ``feature_extraction``'s) is kept once, under the first table by name.
    """
    if a.resolve() == b.resolve():
        raise ConfigError(f"{a} named twice: a report compared with itself replicates every verdict")
    if pool:
        refuse_one_dataset([report_identity(a), report_identity(b)])
    out = comparisons([a, b])
    out["agreement"] = [agreement(r.verdict_a, r.delta_a, r.verdict_b, r.delta_b) for r in out.itertuples(index=False)]
    tested = out.verdict_a.isin(TESTED) & out.verdict_b.isin(TESTED)
    out["z_between"] = ((out.delta_a - out.delta_b) / np.hypot(out.se_a, out.se_b)).where(tested)
    out["p_between_holm"] = holm(list(2 * stats.norm.sf(out.z_between.abs())))
    if pool:
        pool_tests(out, ["a", "b"])
    return out


def compare_rows(a: Path, b: Path) -> pd.DataFrame:
    """Every row both reports hold, its own pooled value in each (the reference rows' too), and their difference
    over its standard error: ``z`` and its two-sided p Holm-corrected over the page.

    Why beside :func:`compare_reports`: every Δ of a table shares its reference row, so one reference that moved
    between two draws moves all of them, and their Σz² counts that one shift as many times as the table has rows.
    The rows' own values say which row moved. They do not say whether two draws may be pooled: a draw's rows share
    its test episodes, so a harder draw lowers every row together, and the Δs are what cancel that. The SEs come
    from bootstrap CIs over each row's pooled predictions, in which an episode tested by several seeds counts
    several times, so this check is liberal (over episodes, rows' SEs measured 1.3–1.5× as wide: docs/benchmark.md).
    """
    out = side_by_side([a, b], row_values, ROW_COLUMNS)
    out = out.dropna(subset=["value_a", "value_b"])
    # one row's runs in several tables (the full model is the reference of four), under any label: once, the first
    out = out.drop_duplicates(subset=["metric", "value_a", "se_a", "value_b", "se_b"]).reset_index(drop=True)
    out["z"] = (out.value_a - out.value_b) / np.hypot(out.se_a, out.se_b)
    out["p_holm"] = holm(list(2 * stats.norm.sf(out.z.abs())))
    return out


def _points(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:+.1f}"


def _mde(value: float) -> str:
    return "" if math.isnan(value) else f" (MDE {value:.1f})"


def _verdict(verdict: str, mde: float) -> str:
    return f"{verdict}{_mde(mde)}" if verdict == "not resolved" else verdict


def _between(comparison: pd.DataFrame) -> list[str]:
    """The summary of the reports' differences against their own noise."""
    z = comparison.z_between.dropna()
    if z.empty:
        return []
    beyond = int((comparison.p_between_holm < ALPHA).sum())
    q = float((z**2).sum())
    return [
        f"Between the reports: Σz² = {q:.1f} over {len(z)} comparisons (about {len(z)} when the reports differ by "
        f"no more than their tests' own sampling error; χ² p = {stats.chi2.sf(q, len(z)):.2g}, rough: a table's "
        f"comparisons share its reference row); **{beyond}** beyond noise (Holm over the page, α = {ALPHA}).",
        "",
    ]


def _rows_moved(rows: pd.DataFrame) -> list[str]:
    """The summary of the rows' own values: which rows moved between the reports beyond their noise."""
    if rows.empty:
        return []
    q, moved = float((rows.z**2).sum()), int((rows.p_holm < ALPHA).sum())
    largest = rows.loc[rows.z.abs().sort_values(ascending=False).index[:ROWS_NAMED]]
    named = "; ".join(
        f"{r.table} / {r.variant}{' (reference)' if r.reference_a or r.reference_b else ''} {r.metric} "
        f"{r.value_a:.1f} → {r.value_b:.1f} (z {r.z:+.2f}{', beyond noise' if r.p_holm < ALPHA else ''})"
        for r in largest.itertuples(index=False)
    )
    return [
        f"The rows' own values (each row's pooled value, reference rows included, over its bootstrap SE; liberal, "
        f"and a harder draw moves every row: `compare_rows`): Σz² = {q:.1f} over {len(rows)} rows, mean z "
        f"{rows.z.mean():+.2f}; **{moved}** moved beyond noise (Holm over the page). Largest: {named}.",
        "",
    ]


def _median_mdes(comparison: pd.DataFrame, pooled: bool, episodes: bool) -> list[str]:
    """Median MDE per table, for each report (and pooled, over episodes too where given): what each could resolve."""
    named = {"mde_a": "median MDE A", "mde_b": "median MDE B"}
    named |= {"mde_pooled": "median MDE pooled"} if pooled else {}
    named |= {"mde_pooled_episodes": "pooled, over episodes"} if episodes else {}
    medians = comparison[comparison.z_between.notna()].groupby("table")[list(named)].median()
    header = ["table", *named.values()]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for table, row in medians.iterrows():
        lines.append(f"| {table} | " + " | ".join("–" if np.isnan(row[c]) else f"{row[c]:.1f}" for c in named) + " |")
    return [*lines, ""]


def to_markdown(
    comparison: pd.DataFrame, a: ReportIdentity, b: ReportIdentity, rows: pd.DataFrame | None = None
) -> str:
    """The comparison as a Markdown page: which runs, a count per agreement, the reports' differences against
    their noise (and, given ``rows`` from :func:`compare_rows`, the rows that moved), median MDEs, then every
    comparison (with the pooled test when ``compare_reports`` pooled)."""
    pooled = "verdict_pooled" in comparison.columns
    episodes = pooled and bool((comparison.verdict_pooled_episodes != "").any())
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
        "ways. z (A − B): the reports' difference in Δ over its standard error (from their MDEs); beyond noise "
        "where their own sampling error does not explain it (Holm over the page).",
        "",
        "Counts: " + ", ".join(f"{name} {int(counts.get(name, 0))}" for name in AGREEMENTS) + ".",
        "",
        *_between(comparison),
        *(_rows_moved(rows) if rows is not None else []),
    ]
    if pooled:
        resolved = comparison.verdict_pooled.isin(RESOLVED)
        lines += [
            "Pooled as two independent draws (fixed effect, inverse-variance weights; Holm within each table): "
            f"**{int(resolved.sum())}** of {int((comparison.verdict_pooled != '').sum())} comparisons resolved "
            "on these draws' test sets.",
            "",
        ]
    if episodes:
        resolved = comparison.verdict_pooled_episodes.isin(RESOLVED)
        lines += [
            "Over test episodes (the same pooled Δ, its SE from each report's bootstrap over its test episodes: the "
            f"unit a claim about new episodes resamples): **{int(resolved.sum())}** of "
            f"{int((comparison.verdict_pooled_episodes != '').sum())} resolved.",
            "",
        ]
    lines += _median_mdes(comparison, pooled, episodes)
    header = ["table", "row", "metric", "Δ A", "A", "Δ B", "B", "agreement", "z (A − B)"]
    header += ["Δ pooled", "pooled"] if pooled else []
    header += ["pooled, over episodes"] if episodes else []
    lines += ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for r in comparison.itertuples(index=False):
        beyond = " (beyond noise)" if r.p_between_holm < ALPHA else ""
        cells = [r.table, r.variant, r.metric, _points(r.delta_a), _verdict(r.verdict_a, r.mde_a)]
        cells += [_points(r.delta_b), _verdict(r.verdict_b, r.mde_b), r.agreement]
        cells.append("–" if math.isnan(r.z_between) else f"{r.z_between:+.2f}{beyond}")
        if pooled:
            cells += [_points(r.delta_pooled), _verdict(r.verdict_pooled, r.mde_pooled) or "–"]
        if episodes:
            cells.append(_verdict(r.verdict_pooled_episodes, r.mde_pooled_episodes) or "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_comparison(a: Path, b: Path, out: Path | None, pool: bool = False) -> str:
    """Compare reports ``a`` and ``b`` (pooling their tests with ``pool``); write ``out`` (Markdown), its CSV twin
    and the rows' own values (``<out>-rows.csv``) when given; return the Markdown."""
    comparison, rows = compare_reports(a, b, pool), compare_rows(a, b)
    text = to_markdown(comparison, report_identity(a), report_identity(b), rows)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(out, text)
        comparison.to_csv(out.with_suffix(".csv"), index=False, float_format="%.4f")
        rows.to_csv(out.with_name(f"{out.stem}-rows.csv"), index=False, float_format="%.4f")
    return text
