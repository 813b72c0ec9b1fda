"""Pool independent dataset draws: each comparison's paired tests from several reports, combined as measurements
of one difference.

Why: one standard-profile draw (n = 500 predictions a row) resolves about 7 F points and the paper's claims
are 2–6 apart. More seeds of one draw test its 249 episodes again, which narrows the permutation tests but not
the SE over episodes; independent draws (different dataset seeds) add episodes, so k of them pooled shrink both
by about √k (docs/benchmark.md, "Two independent draws, pooled").

How, for each (table, row, metric) tested in at least two of the reports: the fixed-effect combination, each
draw's Δ weighted by 1 / SE² of its test (normal approximation) — pooled Δ and SE, a two-sided p Holm-corrected
within each table's metric as the reports' own were, the MDE at Holm's first-step level and a verdict
(``_pooled``: do the rows differ on these draws' test sets). Where every draw pooled gives its SE over test
episodes, the same Δ sized by those (``_pooled_episodes``: do they differ on new episodes of the simulator).
Whether the draws may be pooled at all is measured on the way: Cochran's Q, Σ w (Δ − Δ̄)², is χ² with
(draws − 1) degrees of freedom when the draws measure one difference; for two draws it is the square of
``bench compare``'s z (A − B). Reports of one dataset, or of one episode plan on two machines, are refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from benchmark.render.readback import (
    RESOLVED,
    TESTED,
    ReportIdentity,
    comparisons,
    labels,
    refuse_one_dataset,
    report_identity,
)
from benchmark.render.stats import ALPHA, holm, minimum_detectable_effect
from clue_ai import atomic
from clue_ai.errors import ConfigError

MIN_DRAWS = 2  # a comparison one draw alone tested is that draw's result, not a pooled one


def pool_tests(out: pd.DataFrame, names: Sequence[str]) -> None:
    """Add to ``out`` (one comparison a row, with ``delta_<name>``, ``se_<name>``, ``se_episodes_<name>`` and
    ``verdict_<name>`` for each report name) the fixed-effect combination of the draws that tested it (module
    docstring): ``draws``, ``delta_pooled``, ``q_between`` and ``q_df``, and for the tests' SEs (suffix ``""``)
    and the SEs over episodes (``_episodes``) ``se_pooled``, ``p_pooled_holm``, ``mde_pooled`` and
    ``verdict_pooled`` ("" where not pooled)."""
    tested = np.column_stack([out[f"verdict_{name}"].isin(TESTED) for name in names])
    delta = np.where(tested, out[[f"delta_{name}" for name in names]].to_numpy(float), np.nan)
    se = np.where(tested, out[[f"se_{name}" for name in names]].to_numpy(float), np.nan)
    weight = np.nan_to_num(1 / se**2, nan=0.0, posinf=0.0)
    draws = (weight > 0).sum(axis=1)
    poolable = draws >= MIN_DRAWS
    share = weight / np.where(poolable, weight.sum(axis=1), np.nan)[:, None]  # each draw's weight; NaN: not pooled
    pooled = np.where(poolable, np.nansum(share * np.nan_to_num(delta), axis=1), np.nan)
    spread = np.nansum(weight * (np.nan_to_num(delta) - np.nan_to_num(pooled)[:, None]) ** 2, axis=1)
    out["draws"] = draws
    out["delta_pooled"] = pooled
    out["q_between"] = np.where(poolable, spread, np.nan)
    out["q_df"] = np.where(poolable, draws - 1, np.nan)
    episodes = np.where(tested, out[[f"se_episodes_{name}" for name in names]].to_numpy(float), np.nan)
    for suffix, ses in (("", se), ("_episodes", episodes)):
        # Var(Σ w_i Δ_i / Σ w_i) with the tests' weights w_i: their own SEs for "", the episodes' otherwise;
        # NaN when a draw that carries weight lacks its SE over episodes (rendered before there was one)
        missing = ((weight > 0) & np.isnan(ses)).any(axis=1)
        variance = np.nansum((share * ses) ** 2, axis=1)
        _verdicts(out, suffix, pd.Series(np.where(poolable & ~missing, np.sqrt(variance), np.nan), index=out.index))


def _verdicts(out: pd.DataFrame, suffix: str, se: pd.Series) -> None:
    """The pooled SE's p (Holm within each table's metric), MDE at Holm's first-step level and verdict."""
    p = pd.Series(2 * stats.norm.sf((out.delta_pooled / se).abs()), index=out.index)
    out[f"se_pooled{suffix}"], out[f"p_pooled{suffix}_holm"], out[f"mde_pooled{suffix}"] = se, np.nan, np.nan
    for _, family in out[se.notna()].groupby(["table", "metric"]):
        out.loc[family.index, f"p_pooled{suffix}_holm"] = holm(list(p[family.index]))
        level = ALPHA / len(family)  # Holm's first step, as a report's own MDE
        out.loc[family.index, f"mde_pooled{suffix}"] = [minimum_detectable_effect(v, level) for v in se[family.index]]
    resolved = out[f"p_pooled{suffix}_holm"] < ALPHA
    direction = np.where(out.delta_pooled > 0, "better", "worse")
    out[f"verdict_pooled{suffix}"] = np.where(se.isna(), "", np.where(resolved, direction, "not resolved"))


def pool_reports(folders: Sequence[Path]) -> pd.DataFrame:
    """Every comparison any of the reports holds, each report's Δ, SE and verdict beside the pooled test of those
    that tested it (:func:`pool_tests`) and the draws' heterogeneity ``q_between`` with its χ² p, Holm-corrected
    over the page (``p_between_holm``). A comparison another table holds with the same numbers in every report
    (``time_elapsed`` re-tabulates ``feature_extraction``'s runs) is kept once, under the first table by name."""
    if len(folders) < MIN_DRAWS:
        raise ConfigError(f"pooling needs at least {MIN_DRAWS} reports of independent draws, got {len(folders)}")
    if len(set(map(Path.resolve, folders))) < len(folders):
        raise ConfigError("one report named twice: pooling it would count its episodes twice")
    refuse_one_dataset([report_identity(folder) for folder in folders])
    names = labels(len(folders))
    out = comparisons(folders)
    pool_tests(out, names)
    p_between = np.where(out.q_df > 0, stats.chi2.sf(out.q_between, out.q_df), np.nan)
    out["p_between_holm"] = holm(list(p_between))
    return out


def _cell(delta: float, verdict: str) -> str:
    if np.isnan(delta):
        return "–"
    return f"{delta:+.1f}, {verdict}" if verdict in RESOLVED else f"{delta:+.1f}"


def _pooled_cell(verdict: str, mde: float) -> str:
    if not verdict:
        return "–"
    return f"not resolved (MDE {mde:.1f})" if verdict == "not resolved" else verdict


def to_markdown(pooled: pd.DataFrame, identities: Sequence[ReportIdentity]) -> str:
    """The pooled comparisons as a Markdown page: which draws, whether they measure one difference (Q), how many
    comparisons the pooled tests resolve, the median MDEs per table, then every comparison."""
    names = [name.upper() for name in labels(len(identities))]
    episodes = bool((pooled.verdict_pooled_episodes != "").any())
    lines = [f"# {len(identities)} independent draws, pooled", ""]
    for name, ident in zip(names, identities, strict=True):
        lines.append(
            f"- **{name}**: `{ident.folder}`: profile `{ident.profile}`, commit `{ident.commit}`, "
            f"device {ident.device}; dataset {ident.fingerprints}"
        )
    tested = pooled[pooled.q_df > 0]
    q, df = float(tested.q_between.sum()), int(tested.q_df.sum())
    beyond = int((pooled.p_between_holm < ALPHA).sum())
    lines += [
        "",
        "Each comparison is a row against its table's reference row (Δ in points, the verdict where resolved), in "
        "every draw that tested it, and the draws' tests pooled (fixed effect, inverse-variance weights; p "
        "Holm-corrected within each table's metric; the MDE where not resolved). Q: Cochran's heterogeneity, "
        "Σ w (Δ − Δ̄)², about its degrees of freedom (draws − 1) when the draws measure one difference.",
        "",
        f"Between the draws: Q = {q:.1f} over {df} degrees of freedom (χ² p = {stats.chi2.sf(q, df):.2g}, rough: a "
        f"table's comparisons share its reference row); **{beyond}** comparisons beyond noise (Holm over the page, "
        f"α = {ALPHA}).",
        "",
        f"Pooled on these draws' test sets: **{int(pooled.verdict_pooled.isin(RESOLVED).sum())}** of "
        f"{int((pooled.verdict_pooled != '').sum())} comparisons resolved.",
        "",
    ]
    if episodes:
        lines += [
            "Over test episodes (the same pooled Δ, its SE from each draw's bootstrap over its test episodes: the "
            f"unit a claim about new episodes resamples): **{int(pooled.verdict_pooled_episodes.isin(RESOLVED).sum())}"
            f"** of {int((pooled.verdict_pooled_episodes != '').sum())} resolved.",
            "",
        ]
    mdes = {f"mde_{name.lower()}": f"median MDE {name}" for name in names} | {"mde_pooled": "pooled"}
    mdes |= {"mde_pooled_episodes": "pooled, over episodes"} if episodes else {}
    medians = pooled[pooled.verdict_pooled != ""].groupby("table")[list(mdes)].median()
    lines += ["| table | " + " | ".join(mdes.values()) + " |", "|" + " --- |" * (len(mdes) + 1)]
    for table, row in medians.iterrows():
        lines.append(f"| {table} | " + " | ".join("–" if np.isnan(v) else f"{v:.1f}" for v in row) + " |")
    header = ["table", "row", "metric", *(f"Δ {name}" for name in names), "Q (df)", "Δ pooled", "pooled"]
    header += ["pooled, over episodes"] if episodes else []
    lines += ["", "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for _, r in pooled.iterrows():
        cells = [r.table, r.variant, r.metric]
        cells += [_cell(r[f"delta_{name.lower()}"], r[f"verdict_{name.lower()}"]) for name in names]
        beyond_noise = " (beyond noise)" if r.p_between_holm < ALPHA else ""
        cells.append("–" if np.isnan(r.q_df) else f"{r.q_between:.1f} ({int(r.q_df)}){beyond_noise}")
        cells.append("–" if np.isnan(r.delta_pooled) else f"{r.delta_pooled:+.1f}")
        cells.append(_pooled_cell(r.verdict_pooled, r.mde_pooled))
        if episodes:
            cells.append(_pooled_cell(r.verdict_pooled_episodes, r.mde_pooled_episodes))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_pooled(folders: Sequence[Path], out: Path | None) -> str:
    """Pool the reports ``folders``; write ``out`` (Markdown) and its CSV twin when given; return the Markdown."""
    pooled = pool_reports(folders)
    text = to_markdown(pooled, [report_identity(folder) for folder in folders])
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(out, text)
        pooled.to_csv(out.with_suffix(".csv"), index=False, float_format="%.4f")
    return text
