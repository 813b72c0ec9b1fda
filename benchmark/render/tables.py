"""Tables as the paper prints them: mean ± std over seeds, ours beside the paper's, in Markdown, LaTeX and CSV."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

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


@dataclass
class Table:
    name: str
    title: str
    metrics: list[str]
    rows: list[TableRow]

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


def to_markdown(table: Table) -> str:
    header = ["", *[f"{HEADERS.get(m, m)} (ours)" for m in table.metrics]]
    header += [f"{HEADERS.get(m, m)} (paper)" for m in table.metrics] + ["seeds"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in table.rows:
        cells = [row.label, *[format_ours(row, m) for m in table.metrics]]
        cells += [format_paper(row, m) for m in table.metrics] + [f"{row.seeds}/{row.expected_seeds}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _tex(text: str) -> str:
    return text.replace("±", r"$\pm$").replace("&", r"\&").replace("_", r"\_").replace("–", "--")


def to_latex(table: Table) -> str:
    n = len(table.metrics)
    lines = [
        r"\begin{table}[h]",
        r"\centering",
        rf"\caption{{{_tex(table.title)} (ours / paper, $\mu \pm \sigma$).}}",
        r"\begin{tabular}{l" + "c" * (2 * n) + "}",
        r"\hline",
        " & " + " & ".join(rf"\multicolumn{{2}}{{c}}{{{HEADERS.get(m, m)}}}" for m in table.metrics) + r" \\",
        " & " + " & ".join(["ours & paper"] * n) + r" \\ \hline",
    ]
    for row in table.rows:
        cells = []
        for metric in table.metrics:
            cells += [format_ours(row, metric), format_paper(row, metric)]
        lines.append(_tex(row.label) + " & " + " & ".join(_tex(c) for c in cells) + r" \\")
    lines += [r"\hline", r"\end{tabular}", rf"\label{{tab:{table.name}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    columns = ["variant", "seeds"]
    for metric in table.metrics:
        columns += [f"{metric}_mean", f"{metric}_std", f"paper_{metric}_mean", f"paper_{metric}_std"]
    writer.writerow(columns)
    for row in table.rows:
        cells: list[object] = [row.label, row.seeds]
        for metric in table.metrics:
            ours = row.ours.get(metric)
            paper = row.paper.get(metric)
            s = _scale(metric)
            cells += [f"{s * ours.mean:.4f}" if ours else "", f"{s * ours.std:.4f}" if ours else ""]
            cells += [paper[0] if paper else "", "" if not paper or paper[1] is None else paper[1]]
        writer.writerow(cells)
    return out.getvalue()
