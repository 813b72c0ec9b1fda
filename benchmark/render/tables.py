"""Tables as the paper prints them — mean ± std over seeds, ours beside the paper's — plus what the paper does not
print: the pooled F1's 95 % CI, n, the Holm-corrected paired comparison with the reference row and the
smallest difference it could have resolved (MDE) (:mod:`benchmark.render.stats`). In Markdown, LaTeX and CSV."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

import numpy as np

from benchmark.render.stats import RowStats
from clue_ai.metrics import MeanStd

SCORES = {"precision", "recall", "f1", "accuracy"}  # shown in percent, as in the paper
HEADERS = {
    "precision": "Precision",
    "recall": "Recall",
    "f1": "F-score",
    "accuracy": "Accuracy",
    "train_seconds": "Train (s)",
    "train_seconds_per_epoch": "Train / epoch (s)",
    "test_seconds": "Test (s)",
}


@dataclass
class TableRow:
    label: str
    ours: dict[str, MeanStd]
    paper: dict[str, tuple[float, float | None]] = field(default_factory=dict)
    seeds: int = 0
    expected_seeds: int = 0
    stats: RowStats | None = None


@dataclass
class Table:
    name: str
    title: str
    metrics: list[str]
    rows: list[TableRow]
    reference_reason: str | None = None  # why that row is the reference, when the spec does not say

    @property
    def complete(self) -> bool:
        return all(r.seeds == r.expected_seeds for r in self.rows)


def _scale(metric: str) -> float:
    return 100.0 if metric in SCORES else 1.0


def format_ours(row: TableRow, metric: str) -> str:
    value = row.ours.get(metric)
    if value is None:
        return "–"
    s = _scale(metric)
    return f"{s * value.mean:.2f} ± {s * value.std:.2f}"


def format_paper(row: TableRow, metric: str) -> str:
    value = row.paper.get(metric)
    if value is None:
        return "–"
    mean, std = value
    return f"{mean:.2f}" if std is None else f"{mean:.2f} ± {std:.2f}"


STATS_HEADERS = ["F-score 95 % CI (pooled)", "n", "Δ F-score vs ref.", "p (Holm)", "MDE", "vs reference"]


def format_mde(stats: RowStats) -> str:
    """The minimum detectable effect in F-score points, ``–`` where there is none."""
    return "–" if np.isnan(stats.mde) else f"{100 * stats.mde:.1f}"


def verdict_text(stats: RowStats) -> str:
    """The verdict, an unresolved one with the difference the data could have resolved: ``not resolved (MDE 5.1)``."""
    if stats.verdict == "not resolved" and not np.isnan(stats.mde):
        return f"not resolved (MDE {format_mde(stats)})"
    return stats.verdict


def format_stats(row: TableRow) -> list[str]:
    """The CI, n, difference, corrected p-value, MDE and verdict cells of a row."""
    st = row.stats
    if st is None:
        return ["–"] * len(STATS_HEADERS)
    cells = [f"[{100 * st.ci_low:.1f}, {100 * st.ci_high:.1f}]", str(st.n)]
    if st.is_reference or st.verdict == "no reference":
        return [*cells, "–", "–", "–", st.verdict]
    return [*cells, f"{100 * st.delta:+.1f}", f"{st.p_holm:.3g}", format_mde(st), verdict_text(st)]


def significance_note(table: Table) -> str:
    """One sentence under a table: what its paired tests resolve and what they do not."""
    rows = [r for r in table.rows if r.stats is not None]
    reference = next((r.label for r in rows if r.stats.is_reference), None)
    if reference is None:
        return "*No reference row: no paired comparisons.*\n"
    tested = [r for r in rows if not r.stats.is_reference]
    resolved = [r for r in tested if r.stats.verdict in ("better", "worse")]
    unresolved = [r for r in tested if r.stats.verdict == "not resolved"]
    parts = [f"{r.label} is {r.stats.verdict} than {reference}" for r in resolved]
    how = "same splits and seeds; Holm-corrected, α = 0.05"
    text = f"*Paired tests against **{reference}** ({'; '.join(filter(None, [table.reference_reason, how]))}): "
    text += "; ".join(parts) if parts else "no difference is resolved"
    if unresolved:
        named = [r.label if np.isnan(r.stats.mde) else f"{r.label} (MDE {format_mde(r.stats)})" for r in unresolved]
        text += f". The data do not tell {', '.join(named)} apart from {reference}"
        if any(not np.isnan(r.stats.mde) for r in unresolved):
            text += " (MDE: the smallest difference in F-score points these pairs resolve with 80 % power)"
    return text + ".*\n"


def to_markdown(table: Table) -> str:
    header = ["", *[f"{HEADERS.get(m, m)} (ours)" for m in table.metrics]]
    header += [f"{HEADERS.get(m, m)} (paper)" for m in table.metrics] + ["seeds", *STATS_HEADERS]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in table.rows:
        cells = [row.label, *[format_ours(row, m) for m in table.metrics]]
        cells += [format_paper(row, m) for m in table.metrics] + [f"{row.seeds}/{row.expected_seeds}"]
        lines.append("| " + " | ".join([*cells, *format_stats(row)]) + " |")
    return "\n".join(lines) + "\n"


def _tex(text: str) -> str:
    return text.replace("±", r"$\pm$").replace("&", r"\&").replace("_", r"\_").replace("–", "--")


def to_latex(table: Table) -> str:
    n = len(table.metrics)
    lines = [
        r"\begin{table}[h]",
        r"\centering",
        rf"\caption{{{_tex(table.title)} (ours / paper, $\mu \pm \sigma$).}}",
        r"\begin{tabular}{l" + "c" * (2 * n) + "cccccc}",
        r"\hline",
        " & "
        + " & ".join(rf"\multicolumn{{2}}{{c}}{{{HEADERS.get(m, m)}}}" for m in table.metrics)
        + " & 95 \\% CI & $n$ & $\\Delta$ & $p_\\mathrm{Holm}$ & MDE & vs ref. \\\\",
        " & " + " & ".join(["ours & paper"] * n) + " & & & & & & " + r" \\ \hline",
    ]
    for row in table.rows:
        cells = []
        for metric in table.metrics:
            cells += [format_ours(row, metric), format_paper(row, metric)]
        cells += format_stats(row)
        lines.append(_tex(row.label) + " & " + " & ".join(_tex(c) for c in cells) + r" \\")
    lines += [r"\hline", r"\end{tabular}", rf"\label{{tab:{table.name}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    columns = ["variant", "seeds"]
    for metric in table.metrics:
        columns += [f"{metric}_mean", f"{metric}_std", f"paper_{metric}_mean", f"paper_{metric}_std"]
    columns += ["n", "f1_pooled", "f1_ci_low", "f1_ci_high", "delta_f1_vs_reference", "p_value", "p_holm"]
    columns += ["mde_f1", "verdict"]
    writer.writerow(columns)
    for row in table.rows:
        cells: list[object] = [row.label, row.seeds]
        for metric in table.metrics:
            ours = row.ours.get(metric)
            paper = row.paper.get(metric)
            s = _scale(metric)
            cells += [f"{s * ours.mean:.4f}" if ours else "", f"{s * ours.std:.4f}" if ours else ""]
            cells += [paper[0] if paper else "", "" if not paper or paper[1] is None else paper[1]]
        st = row.stats
        if st is None:
            cells += [""] * 9
        else:
            tested = not (st.is_reference or st.verdict == "no reference")
            cells += [st.n, f"{100 * st.f1:.4f}", f"{100 * st.ci_low:.4f}", f"{100 * st.ci_high:.4f}"]
            cells += [f"{100 * st.delta:.4f}", f"{st.p:.4g}", f"{st.p_holm:.4g}"] if tested else ["", "", ""]
            cells += ["" if np.isnan(st.mde) else f"{100 * st.mde:.4f}", st.verdict]
        writer.writerow(cells)
    return out.getvalue()
