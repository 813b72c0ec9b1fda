"""Tables as the paper prints them — mean ± std over seeds, ours beside the paper's — plus what the paper does not
print: the pooled F1's 95 % CI, n, the Holm-corrected paired comparison with the reference row and the
smallest difference it could have resolved (MDE) (:mod:`benchmark.render.stats`). In Markdown, LaTeX and CSV.

A detection table (``task: detection``) prints each metric as mean ± std over seeds with the pooled value's CI,
the paired comparison of its headline metric (AUROC) in columns and the other metrics' verdicts in one cell;
its CSV carries every metric's numbers."""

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
    "failure_f1": "Failure F1",
    "balanced_accuracy": "Balanced accuracy",
    "auroc": "AUROC",
}
SCORES |= {"failure_f1", "balanced_accuracy", "auroc"}
HEADLINE = "auroc"  # a detection table's paired comparison in columns (the threshold-free metric)


@dataclass
class TableRow:
    label: str
    ours: dict[str, MeanStd]
    paper: dict[str, tuple[float, float | None]] = field(default_factory=dict)
    seeds: int = 0
    expected_seeds: int = 0
    stats: RowStats | None = None  # the headline metric's (F-score; a detection table's AUROC)
    by_metric: dict[str, RowStats] = field(default_factory=dict)  # a detection table's, every metric's
    trained_on: str = ""  # a detection table's: `7 classes` or `binary`


@dataclass
class Table:
    name: str
    title: str
    metrics: list[str]
    rows: list[TableRow]
    reference_reason: str | None = None  # why that row is the reference, when the spec does not say
    normal_class: str | None = None  # a detection table's normal class (None: an identification table)
    failure_share: float = float("nan")  # a detection table's: the failures' share of the pooled test episodes

    @property
    def headline(self) -> str:
        """The metric whose paired comparison the columns print (and the note under the table words)."""
        if self.normal_class is None:
            return "f1"
        return HEADLINE if HEADLINE in self.metrics else self.metrics[0]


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


def stats_headers(metric: str = "f1") -> list[str]:
    """The headers of :func:`format_stats`' cells, for ``metric``'s statistics."""
    name = HEADERS.get(metric, metric)
    return [f"{name} 95 % CI (pooled)", "n", f"Δ {name} vs ref.", "p (Holm)", "MDE", "vs reference"]


STATS_HEADERS = stats_headers()


def format_mde(stats: RowStats) -> str:
    """The minimum detectable effect in points (F-score's, or the table's headline metric's), ``–`` where none."""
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
    of = "" if table.normal_class is None else f" of {HEADERS[table.headline]}"
    text = f"*Paired tests{of} against **{reference}** ({'; '.join(filter(None, [table.reference_reason, how]))}): "
    text += "; ".join(parts) if parts else "no difference is resolved"
    if unresolved:
        named = [r.label if np.isnan(r.stats.mde) else f"{r.label} (MDE {format_mde(r.stats)})" for r in unresolved]
        text += f". The data do not tell {', '.join(named)} apart from {reference}"
        if any(not np.isnan(r.stats.mde) for r in unresolved):
            points = HEADERS.get(table.headline, table.headline)
            text += f" (MDE: the smallest difference in {points} points these pairs resolve with 80 % power)"
    return text + "." + _episodes_sentence(tested) + "*\n"


def _episodes_sentence(tested: list[TableRow]) -> str:
    """How much wider the differences' SEs are when test episodes are the sampling unit (stats module docstring)."""
    ratios = [r.stats.se_episodes / r.stats.se for r in tested if r.stats.se > 0 and r.stats.se_episodes > 0]
    if not ratios:
        return ""
    spread = f"{min(ratios):.2f}–{max(ratios):.2f}×, " if len(ratios) > 1 else ""
    return (
        f" The tests are of these test sets; over test episodes (the unit a claim about new episodes resamples) the "
        f"differences' standard errors are {spread}median {float(np.median(ratios)):.2f}× the tests'."
    )


def detection_note(table: Table, constant: dict[str, float]) -> str:
    """One sentence under a detection table: how episodes are scored and what a constant "failure" predictor
    (``constant``: its value of each metric, :func:`benchmark.render.stats.constant_failure`) scores."""
    normal = table.normal_class
    scored = ", ".join(f"{HEADERS[m]} {100 * constant[m]:.1f}" for m in table.metrics)
    return (
        f"*Detection: an episode's failure score is the summed probability of every class but {normal} "
        f"(1 − p({normal}); a binary model's p(failure)), decided a failure at a score ≥ 0.5 — a 7-class argmax can "
        f"disagree. Each cell: mean ± std over seeds [95 % CI of the value pooled over seeds]. Failures are "
        f'{100 * table.failure_share:.1f} % of the test episodes, so a constant "failure" predictor scores {scored}.*\n'
    )


def _metric_cell(row: TableRow, metric: str) -> str:
    """``mean ± std [CI]``: over seeds, and the pooled value's CI."""
    st = row.by_metric.get(metric)
    ci = "" if st is None else f" [{100 * st.ci_low:.1f}, {100 * st.ci_high:.1f}]"
    return format_ours(row, metric) + ci


def _others_cell(table: Table, row: TableRow) -> str:
    """The verdicts of the metrics other than the headline: ``Failure F1: worse; Balanced accuracy: …``."""
    others = [m for m in table.metrics if m != table.headline and m in row.by_metric]
    if row.stats is None or row.stats.is_reference or row.stats.verdict == "no reference":
        return "–"
    return "; ".join(f"{HEADERS[m]}: {verdict_text(row.by_metric[m])}" for m in others) or "–"


def _detection_grid(table: Table) -> tuple[list[str], list[list[str]]]:
    """A detection table's header and cells, shared by its Markdown and LaTeX."""
    header = ["", "trained on", *[HEADERS[m] for m in table.metrics], "seeds", *stats_headers(table.headline)[1:]]
    header.append("other metrics vs ref.")
    rows = []
    for row in table.rows:
        cells = [row.label, row.trained_on, *[_metric_cell(row, m) for m in table.metrics]]
        cells += [f"{row.seeds}/{row.expected_seeds}", *format_stats(row)[1:], _others_cell(table, row)]
        rows.append(cells)
    return header, rows


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(cells) + " |" for cells in rows]) + "\n"


def to_markdown(table: Table) -> str:
    if table.normal_class is not None:
        return _markdown(*_detection_grid(table))
    header = ["", *[f"{HEADERS.get(m, m)} (ours)" for m in table.metrics]]
    header += [f"{HEADERS.get(m, m)} (paper)" for m in table.metrics] + ["seeds", *STATS_HEADERS]
    rows = []
    for row in table.rows:
        cells = [row.label, *[format_ours(row, m) for m in table.metrics]]
        cells += [format_paper(row, m) for m in table.metrics] + [f"{row.seeds}/{row.expected_seeds}"]
        rows.append([*cells, *format_stats(row)])
    return _markdown(header, rows)


def _tex(text: str) -> str:
    return text.replace("±", r"$\pm$").replace("&", r"\&").replace("_", r"\_").replace("–", "--")


def _detection_latex(table: Table) -> list[str]:
    header, rows = _detection_grid(table)
    lines = [
        r"\begin{tabular}{l" + "c" * (len(header) - 1) + "}",
        r"\hline",
        " & ".join(_tex(h).replace("Δ", r"$\Delta$") for h in header) + r" \\ \hline",
    ]
    return lines + [" & ".join(_tex(c) for c in cells) + r" \\" for cells in rows]


def to_latex(table: Table) -> str:
    n = len(table.metrics)
    caption = "$\\mu \\pm \\sigma$ [pooled 95 \\% CI]" if table.normal_class else "ours / paper, $\\mu \\pm \\sigma$"
    lines = [
        r"\begin{table}[h]",
        r"\centering",
        rf"\caption{{{_tex(table.title)} ({caption}).}}",
    ]
    if table.normal_class is not None:
        lines += _detection_latex(table)
    else:
        lines += _identification_latex(table, n)
    lines += [r"\hline", r"\end{tabular}", rf"\label{{tab:{table.name}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def _identification_latex(table: Table, n: int) -> list[str]:
    lines = [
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
    return lines


def _stats_csv(st: RowStats | None) -> list[object]:
    """A row's statistics in the CSV: n, pooled value, CI, Δ, p, p (Holm), MDE (points), verdict and the SE over
    test episodes (points)."""
    if st is None:
        return [""] * 10
    tested = not (st.is_reference or st.verdict == "no reference")
    cells: list[object] = [st.n, f"{100 * st.value:.4f}", f"{100 * st.ci_low:.4f}", f"{100 * st.ci_high:.4f}"]
    cells += [f"{100 * st.delta:.4f}", f"{st.p:.4g}", f"{st.p_holm:.4g}"] if tested else ["", "", ""]
    cells += ["" if np.isnan(st.mde) else f"{100 * st.mde:.4f}", st.verdict]
    return [*cells, "" if np.isnan(st.se_episodes) else f"{100 * st.se_episodes:.4f}"]


def _mean_std_csv(row: TableRow, metric: str) -> list[str]:
    ours, s = row.ours.get(metric), _scale(metric)
    return [f"{s * ours.mean:.4f}" if ours else "", f"{s * ours.std:.4f}" if ours else ""]


def _detection_csv(table: Table, writer) -> None:
    columns = ["variant", "trained_on", "seeds", "n"]
    for m in table.metrics:
        columns += [f"{m}_mean", f"{m}_std", f"{m}_pooled", f"{m}_ci_low", f"{m}_ci_high"]
        columns += [f"delta_{m}_vs_reference", f"p_value_{m}", f"p_holm_{m}", f"mde_{m}", f"verdict_{m}"]
        columns += [f"se_episodes_{m}"]
    writer.writerow(columns)
    for row in table.rows:
        cells: list[object] = [row.label, row.trained_on, row.seeds, row.stats.n if row.stats else ""]
        for m in table.metrics:
            cells += _mean_std_csv(row, m) + _stats_csv(row.by_metric.get(m))[1:]
        writer.writerow(cells)


def to_csv(table: Table) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    if table.normal_class is not None:
        _detection_csv(table, writer)
        return out.getvalue()
    columns = ["variant", "seeds"]
    for metric in table.metrics:
        columns += [f"{metric}_mean", f"{metric}_std", f"paper_{metric}_mean", f"paper_{metric}_std"]
    columns += ["n", "f1_pooled", "f1_ci_low", "f1_ci_high", "delta_f1_vs_reference", "p_value", "p_holm"]
    columns += ["mde_f1", "verdict", "se_episodes_f1"]
    writer.writerow(columns)
    for row in table.rows:
        cells: list[object] = [row.label, row.seeds]
        for metric in table.metrics:
            paper = row.paper.get(metric)
            cells += _mean_std_csv(row, metric)
            cells += [paper[0] if paper else "", "" if not paper or paper[1] is None else paper[1]]
        writer.writerow(cells + _stats_csv(row.stats))
    return out.getvalue()
