"""Rendering a reproduction: read the recorded runs back from MLflow and write tables, figures and an index.

The renderer never trains, never opens a dataset and never uses in-memory results: it reads
the spec files (which rows and outputs to draw) and, from MLflow alone, the finished seed runs of
each spec's experiment under the profile. A variant's runs are those of its most recently run
configuration (the ``variant_hash`` tag: an older configuration of the same label, e.g. before a
dataset or weights change, is ignored and counted in the index), one per seed. It aggregates
metrics over seeds and downloads the artifacts it plots (confusion matrices, Grad-CAM maps).
Rendering the same recorded runs twice gives identical tables and figures (the index and ``report.json``
also say when they were generated).
"""

from __future__ import annotations

import io
import json
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from benchmark.records import (
    detection_key,
    detection_metrics,
    noise_key,
    noise_label,
    recorded_classes,
    recurring_seconds,
    run_seconds,
)
from benchmark.render.figures import (
    NoiseSeries,
    confusion_grid_png,
    gradcam_png,
    metric_bars_png,
    noise_bars_png,
)
from benchmark.render.stats import (
    DETECTION,
    Predictions,
    chance_f1,
    constant_failure,
    parse_detection,
    parse_predictions,
    table_stats,
)
from benchmark.render.tables import (
    Table,
    TableRow,
    detection_note,
    significance_note,
    to_csv,
    to_latex,
    to_markdown,
)
from benchmark.spec import ExperimentSpec, Output
from benchmark.tracking import RunStore
from clue_ai import atomic
from clue_ai.errors import ConfigError
from clue_ai.metrics import MeanStd, aggregate, mean_confusion

logger = logging.getLogger(__name__)

PAPER_FILE = Path(__file__).resolve().parents[1] / "paper_results.yaml"
TIMINGS = {"train_seconds", "train_seconds_per_epoch", "test_seconds"}  # tables of these get a note on conditions


def load_paper(path: Path = PAPER_FILE) -> dict[str, Any]:
    return yaml.safe_load(path.read_text())


@dataclass
class SpecReport:
    """What was rendered for one spec, for the index."""

    spec: ExperimentSpec
    files: list[Path] = field(default_factory=list)
    markdown: list[str] = field(default_factory=list)
    provenance: set[str] = field(default_factory=set)
    devices: set[str] = field(default_factory=set)
    datasets: set[tuple[str, str]] = field(default_factory=set)  # (folder, fingerprint) its runs trained on
    seeds_found: int = 0
    seeds_expected: int = 0
    ignored: int = 0  # finished runs of older configurations of the same variants
    skipped: str | None = None  # why an optional spec did not run (benchmark.datasets.unconfigured)
    run_seconds: dict[str, float] = field(default_factory=dict)  # by variant: its executed runs' (recorded_cost)


def recorded_runs(
    run_store: RunStore, spec: ExperimentSpec, profile: str
) -> tuple[dict[str, list], dict[str, int], int]:
    """The spec's finished runs under ``profile``: by variant label (its newest configuration, one run per
    seed, in seed order), the seeds each variant planned, and how many older-configuration runs were ignored."""
    by_label: dict[str, dict[str, list]] = {v.label: {} for v in spec.variants}
    for run in run_store.finished_runs(spec.name):
        tags = run.data.tags
        if tags.get("profile") == profile and tags.get("variant") in by_label:
            by_label[tags["variant"]].setdefault(tags.get("variant_hash", "?"), []).append(run)
    grouped: dict[str, list] = {}
    planned: dict[str, int] = {}
    ignored = 0
    for label, configs in by_label.items():
        if not configs:
            grouped[label], planned[label] = [], 0
            continue
        newest = max(configs.values(), key=lambda runs: max(r.info.start_time for r in runs))
        ignored += sum(len(runs) for runs in configs.values() if runs is not newest)
        per_seed = {}
        for run in sorted(newest, key=lambda r: r.info.start_time):
            per_seed[int(run.data.tags.get("seed", 0))] = run  # the latest run of a seed wins
        grouped[label] = [per_seed[seed] for seed in sorted(per_seed)]
        planned[label] = max(int(r.data.tags.get("seeds_planned", 0)) for r in grouped[label])
    return grouped, planned, ignored


def _aggregate(runs: list, metrics: Sequence[str]) -> dict[str, MeanStd]:
    if not runs:
        return {}
    return aggregate([{m: r.data.metrics[m] for m in metrics if m in r.data.metrics} for r in runs])


def _paper_row(paper: dict[str, Any], output: Output, label: str) -> dict[str, tuple[float, float | None]]:
    rows = paper.get("tables", {}).get(output.paper or "", {}).get("rows", {})
    return {metric: tuple(value) for metric, value in rows.get(label, {}).items()}


def _write(path: Path, content: bytes | str, report: SpecReport) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_bytes(path, content.encode("utf-8") if isinstance(content, str) else content)
    report.files.append(path)


@dataclass
class _Recorded:
    """A spec's recorded runs, grouped by variant, and how many seeds each variant should have."""

    spec: ExperimentSpec
    grouped: dict[str, list]
    planned: dict[str, int]
    run_store: RunStore
    paper: dict[str, Any]
    out: Path
    report: SpecReport
    _csv: dict[str, bytes] = field(default_factory=dict)

    def seeds_expected(self, label: str) -> int:
        return self.planned.get(label, 0)

    def noise_levels(self, label: str) -> list[float]:
        runs = self.grouped[label]
        return json.loads(runs[0].data.tags.get("test_noise", "[0.0]")) if runs else []

    def predictions_csv(self, label: str) -> dict[int, bytes]:
        """The row's runs' ``predictions.csv``, by seed (downloaded once)."""
        by_seed = {}
        for run in self.grouped[label]:
            if run.info.run_id not in self._csv:
                self._csv[run.info.run_id] = self.run_store.read_artifact(run.info.run_id, "predictions.csv")
            by_seed[int(run.data.tags.get("seed", 0))] = self._csv[run.info.run_id]
        return by_seed

    def predictions(self, label: str, noise_p: float = 0.0) -> Predictions:
        """The row's test predictions at ``noise_p``, pooled over its seeds (from the runs' predictions.csv)."""
        by_seed = self.predictions_csv(label)
        if not by_seed:
            return Predictions((), np.zeros(0, np.int64), np.zeros(0, np.int64), 1)
        return parse_predictions(by_seed, recorded_classes(next(iter(by_seed.values()))), noise_p)

    def figure(self, output: Output, content: bytes, caption: str) -> str:
        path = self.out / "figures" / f"{output.name}.png"
        _write(path, content, self.report)
        return f"![{caption}](figures/{path.name})\n"


def _render_table(rec: _Recorded, output: Output, labels: list[str]) -> str:
    if rec.spec.task == "detection":
        return _render_detection(rec, output, labels)
    reference, reason = rec.spec.reference_among(labels)
    statistics = table_stats({label: rec.predictions(label) for label in labels}, reference)
    rows = [
        TableRow(
            label,
            _aggregate(rec.grouped[label], output.metrics),
            _paper_row(rec.paper, output, label),
            len(rec.grouped[label]),
            rec.seeds_expected(label),
            statistics.get(label),
        )
        for label in labels
    ]
    table = _write_table(rec, Table(output.name, rec.spec.title, output.metrics, rows, reason))
    table += weights_note(rec.grouped, labels)
    if TIMINGS & set(output.metrics):
        table += "\n" + timing_note([run for label in labels for run in rec.grouped[label]])
    return table


def _render_detection(rec: _Recorded, output: Output, labels: list[str]) -> str:
    """A ``task: detection`` table: every metric from the runs' predictions.csv — per seed for mean ± std (as
    :func:`benchmark.records.detection_metrics` records them), pooled for the CI and the paired tests, each metric
    its own Holm family."""
    normal = rec.spec.normal_class
    reference, reason = rec.spec.reference_among(labels)
    csvs = {label: rec.predictions_csv(label) for label in labels}
    pooled = {label: parse_detection(csvs[label], normal) for label in labels}
    statistics = {metric: table_stats(pooled, reference, DETECTION[metric]) for metric in output.metrics}
    rows = []
    for label in labels:
        per_seed = [detection_metrics(csvs[label][seed], normal) for seed in sorted(csvs[label])]
        ours = aggregate([{m: run[detection_key(m)] for m in output.metrics} for run in per_seed]) if per_seed else {}
        by_metric = {m: statistics[m][label] for m in output.metrics if label in statistics[m]}
        row = TableRow(label, ours, {}, len(rec.grouped[label]), rec.seeds_expected(label), None, by_metric)
        row.trained_on = _trained_on(rec.spec, label, csvs[label])
        rows.append(row)
    table = Table(output.name, rec.spec.title, output.metrics, rows, reason, normal_class=normal)
    for row in rows:
        row.stats = row.by_metric.get(table.headline)
    truth = next((pooled[k].truth for k in (reference, *labels) if k in pooled and len(pooled[k])), np.zeros(0))
    table.failure_share = float(np.mean(truth)) if len(truth) else float("nan")
    text = _write_table(rec, table) + "\n" + detection_note(table, constant_failure(truth))
    return text + weights_note(rec.grouped, labels)


def _trained_on(spec: ExperimentSpec, label: str, csv_by_seed: dict[int, bytes]) -> str:
    """What a detection row's model learnt: ``binary`` (normal vs failure) or its classes (``7 classes``)."""
    variant = next(v for v in spec.variants if v.label == label)
    if variant.train_labels == "binary":
        return "binary"
    if spec.class_map is not None or not csv_by_seed:  # the recorded classes are the test data's
        return "classes"
    return f"{len(recorded_classes(next(iter(csv_by_seed.values()))))} classes"


def weights_note(grouped: dict[str, list], labels: Sequence[str]) -> str:
    """Under a table: which rows' visual features came from ImageNet weights and which from random ones (from the
    runs' ``weights_provenance`` tags), so no reader takes a random-weights row for the paper's pretrained one."""
    rows: dict[str, list[str]] = {}
    for label in labels:
        for provenance in sorted({r.data.tags.get("weights_provenance", "none") for r in grouped[label]}):
            rows.setdefault(_weights_words(provenance), []).append(label)
    if set(rows) <= {"no backbone"}:
        return ""
    parts = [
        f"{words}: {', '.join(names)}"
        for words, names in sorted(rows.items(), key=lambda kv: not kv[0].startswith("ImageNet"))
    ]
    return "\n*Visual features by row — " + "; ".join(parts) + ".*\n"


def _weights_words(provenance: str) -> str:
    """A run's recorded backbone provenance in words: where its weights came from, or that it used none."""
    info = _recorded_weights(provenance)
    if "weights" not in info:
        return "no backbone"
    if info["weights"] == "random":
        return f"random weights ({info.get('backbone')}, not ImageNet)"
    source = info.get("package") or info.get("source") or "file"
    return f"ImageNet weights ({info.get('backbone')}, {source}, sha256 {str(info.get('sha256', '?'))[:8]})"


def timing_note(runs: Sequence) -> str:
    """Under a table of timings: the conditions they were taken in, from the runs' tags.

    Runs executing side by side (``--workers``) share the machine's caches and memory bandwidth, so
    their times are this reproduction's, not one run's alone; seeds fitted together (``fit_together``)
    each record their share of the batch; rows timed under different conditions are not comparable,
    and the note says so.
    """
    conditions = sorted(
        {
            (
                r.data.tags.get("device", "?"),
                r.data.tags.get("threads", "?"),
                r.data.tags.get("workers", "?"),
                r.data.tags.get("fitted_together", "1"),  # runs recorded before fit_together were fitted alone
            )
            for r in runs
        }
    )
    described = [f"on {d} with {t} thread(s) per run, {_side_by_side(w)}{_together(n)}" for d, t, w, n in conditions]
    if not described:
        return ""
    if len(described) > 1:
        return (
            "*Rows were timed under different conditions, not comparable with each other: "
            + "; ".join(described)
            + ".*\n"
        )
    shared = (
        ""
        if conditions[0][2] == "1"
        else "; runs side by side share the machine, so these are times within this reproduction"
    )
    return f"*Timed {described[0]}{shared}. The paper's times are of its own hardware.*\n"


def _together(fitted: str) -> str:
    return "" if fitted == "1" else f", {fitted} seeds fitted together (each run's time is its share of the batch)"


def _side_by_side(workers: str) -> str:
    """The ``workers`` tag in words."""
    if workers == "1":
        return "one run at a time"
    if workers == "dask":
        return "on a Dask cluster's workers"
    if workers.isdigit():
        return f"{workers} runs at once (`--workers {workers}`)"
    return "an unrecorded number of runs at once"


def _write_table(rec: _Recorded, table: Table) -> str:
    for suffix, text in ((".md", to_markdown(table)), (".tex", to_latex(table)), (".csv", to_csv(table))):
        _write(rec.out / "tables" / f"{table.name}{suffix}", text, rec.report)
    return to_markdown(table) + "\n" + significance_note(table)


def _render_confusion(rec: _Recorded, output: Output, labels: list[str]) -> str:
    matrices, classes = {}, None
    for label in labels:
        confusions = [
            json.loads(rec.run_store.read_artifact(r.info.run_id, "confusion.json")) for r in rec.grouped[label]
        ]
        if confusions:
            classes = confusions[0]["classes"]
            matrices[label] = mean_confusion([np.array(c["matrix"]) for c in confusions])
    return rec.figure(output, confusion_grid_png(matrices, classes), rec.spec.title) if matrices else ""


def _render_noise(rec: _Recorded, output: Output, labels: list[str]) -> str:
    """Per variant, one row per pixel-dropout level, each compared with that variant's p = 0 on the same episodes.

    The first variant's table is ``<name>`` (it carries the paper's values); each further variant's is
    ``<name>_<label slug>``, with its own Holm family. The figure draws every variant's bars side by side.
    """
    blocks, series, clean = [], {}, None
    for k, label in enumerate(labels):
        levels = rec.noise_levels(label)
        values = _aggregate(rec.grouped[label], [f"{noise_key(p)}/f1" for p in levels])
        if not values:
            continue
        names = [noise_label(p) for p in levels]
        by_level = {n: rec.predictions(label, p) for n, p in zip(names, levels, strict=True)}
        if clean is None:  # the first drawn variant's noise-free predictions give chance
            clean = by_level[names[0]]
        statistics = table_stats(by_level, names[0])
        points = rec.paper.get("figures", {}).get(output.paper or "", {}).get("points", {}) if k == 0 else {}
        rows = [
            TableRow(
                name,
                {"f1": values[f"{noise_key(p)}/f1"]},
                {m: tuple(v) for m, v in points.get(f"{p:.1f}", {}).items()},
                len(rec.grouped[label]),
                rec.seeds_expected(label),
                statistics.get(name),
            )
            for name, p in zip(names, levels, strict=True)
        ]
        table_name = output.name if k == 0 else f"{output.name}_{_slug(label)}"
        caption = f"**{label}**, table `{table_name}`:\n\n"  # markdown tables carry no title of their own
        blocks.append(caption + _write_table(rec, Table(table_name, f"{rec.spec.title} ({label})", ["f1"], rows)))
        cis = [(100 * r.stats.ci_low, 100 * r.stats.ci_high) if r.stats else (np.nan, np.nan) for r in rows]
        series[label] = NoiseSeries(levels, [r.ours["f1"] for r in rows], cis)
    if not series:
        return ""
    chance = chance_f1(clean.truth, clean.n_classes) if len(clean) else None
    figure = rec.figure(output, noise_bars_png(series, rec.spec.title, chance), rec.spec.title)
    return figure + "\n" + "\n".join(blocks) + weights_note(rec.grouped, list(series))


def _slug(label: str) -> str:
    """A variant label as a file-name part: ``v + att`` → ``v_att``."""
    return re.sub(r"[^a-z0-9]+", "_", label.lower()).strip("_") or "variant"


def _render_bars(rec: _Recorded, output: Output, labels: list[str]) -> str:
    results = {label: _aggregate(rec.grouped[label], output.metrics) for label in labels if rec.grouped[label]}
    if not results:
        return ""
    return rec.figure(output, metric_bars_png(results, output.metrics, rec.spec.title), rec.spec.title)


def _render_gradcam(rec: _Recorded, output: Output, labels: list[str]) -> str:
    for run in rec.grouped[labels[0]]:
        if "gradcam.npz" not in {a.path for a in rec.run_store.client.list_artifacts(run.info.run_id)}:
            continue  # the run's test split had no episode of the target class
        arrays = np.load(io.BytesIO(rec.run_store.read_artifact(run.info.run_id, "gradcam.npz")))
        meta = json.loads(rec.run_store.read_artifact(run.info.run_id, "gradcam.json"))
        title = f"Grad-CAM for {meta['target']} ({meta['episode']}, frame {meta['frame_index']})"
        return rec.figure(output, gradcam_png(arrays["image"], arrays["heatmap"], title), title)
    return ""


RENDERERS = {
    "table": _render_table,
    "confusion": _render_confusion,
    "noise_bars": _render_noise,
    "metric_bars": _render_bars,
    "gradcam": _render_gradcam,
}


def render_spec(
    spec: ExperimentSpec,
    run_store: RunStore,
    profile: str,
    paper: dict[str, Any],
    out: Path,
    recorded: tuple[dict[str, list], dict[str, int], int] | None = None,
) -> SpecReport:
    """Write every output of ``spec`` under ``out`` (tables/, figures/) from its recorded runs (``recorded``: what
    :func:`recorded_runs` gave, when the caller has read it already)."""
    report = SpecReport(spec)
    grouped, planned, report.ignored = recorded or recorded_runs(run_store, spec, profile)
    rec = _Recorded(spec, grouped, planned, run_store, paper, out, report)
    report.seeds_expected = sum(planned.values())
    report.seeds_found = sum(len(runs) for runs in grouped.values())
    if not report.seeds_found:
        others = sorted({r.data.tags.get("profile", "?") for r in run_store.finished_runs(spec.name)})
        if others:  # a mistyped --profile would otherwise render an empty report without a word
            recorded = ", ".join(repr(o) for o in others)
            logger.warning("%s: no runs recorded under profile %r; its runs are under %s", spec.name, profile, recorded)
    for runs in grouped.values():
        for run in runs:
            report.datasets.add(
                (run.data.params.get("dataset_path", "?"), run.data.tags.get("dataset_fingerprint", "?"))
            )
            report.provenance.add(run.data.tags.get("weights_provenance", "none"))
            device, cpu = run.data.tags.get("device", "?"), run.data.tags.get("cpu")
            report.devices.add(f"{device} ({cpu})" if cpu else device)
    report.run_seconds = {label: cost for label, runs in grouped.items() if (cost := recorded_cost(runs)) is not None}
    for output in spec.outputs:
        labels = output.variants or [v.label for v in spec.variants]
        block = RENDERERS[output.kind](rec, output, labels)
        if block:
            report.markdown.append(block)
    return report


def recorded_cost(runs: Sequence) -> float | None:
    """A variant's cost, for the next reproduction's progress estimate (:mod:`benchmark.work`): the median of its
    executed runs' recurring seconds; None when every run was copied from another spec's."""
    executed = [r for r in runs if "copied_from" not in r.data.tags and r.info.end_time]
    if not executed:
        return None
    return float(
        np.median([recurring_seconds(run_seconds(r), r.data.metrics.get("extract_seconds", 0.0)) for r in executed])
    )


def _recorded_weights(provenance: str) -> dict[str, Any]:
    """A run's ``weights_provenance`` tag as a mapping; empty for ``none`` (no backbone) or anything unreadable."""
    try:
        info = json.loads(provenance)
    except json.JSONDecodeError:
        return {}
    return info if isinstance(info, dict) else {}


def render_index(reports: Sequence[SpecReport], out: Path, profile: str, commit: str, paper: dict[str, Any]) -> Path:
    """``reports/README.md``: every table and figure beside the paper's values, with provenance."""
    datasets = set().union(*(r.datasets for r in reports))
    fingerprints = sorted({fingerprint for _, fingerprint in datasets})
    provenance = sorted(set().union(*(r.provenance for r in reports))) if reports else []
    devices = sorted(set().union(*(r.devices for r in reports))) if reports else []
    random_weights = any(_recorded_weights(p).get("weights") == "random" for p in provenance)
    generated = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# CLUE-AI reproduction report",
        "",
        f"Generated {generated} from runs recorded in MLflow, "
        f"profile `{profile}`, commit `{commit[:12]}`, device {', '.join(devices) or '?'}.",
        "",
        "**What these numbers are.** They come from the suite's *simulated* pybullet dataset, not from the "
        "paper's Baxter recordings, so they are not expected to match the paper's values, which are printed "
        "beside them for orientation. "
        + (
            (
                "Backbones without ImageNet weights on the machine that produced this report ran with **random "
                "(not ImageNet) weights**; under each table a line says which rows saw ImageNet features "
                "(EfficientNet-Lite0's install with the suite) and which random ones."
            )
            if random_weights
            else "The backbones ran with the weights recorded below."
        ),
        "",
        "**How to read the tables.** Beside mean ± std over seeds (as the paper prints them), every row gives "
        "the F-score pooled over its seeds' test predictions with a 95 % bootstrap CI, `n` (those predictions) and "
        "a paired test against the spec's reference row on the same splits and seeds (approximate randomisation, "
        "Holm-corrected within the table): `better`/`worse` where the data resolve the difference, `not resolved` "
        "where they do not, with the MDE, the smallest difference in F-score points these pairs resolve with 80 % "
        "power (`not resolved (MDE 5.1)`: a difference that large would most likely have shown). Chance is about "
        "14 % F-score for seven classes. The tests resample test episodes and "
        "seeds, not datasets: a difference resolved here is resolved for this dataset draw (its fingerprint below); "
        "`clue-ai bench compare` sets two reports side by side and pools independent draws (docs/benchmark.md). "
        "`report.json` beside this page holds its profile, commit, devices and datasets for tools.",
        "",
        f"- dataset fingerprint(s): {', '.join(f'`{f}`' for f in fingerprints) or 'none'}",
        f"- weights provenance: {'; '.join(f'`{p}`' for p in provenance) or 'none'}",
        "",
    ]
    for report in reports:
        status = f"{report.seeds_found}/{report.seeds_expected} runs recorded"
        if report.skipped:
            status = report.skipped
        elif report.ignored:
            status += f" ({report.ignored} runs of older configurations ignored)"
        lines += [f"## {report.spec.title}", "", f"Spec `{report.spec.name}` — {status}.", ""]
        notes = []
        for output in report.spec.outputs:
            note = paper.get("figures", {}).get(output.paper or output.name, {}).get("note")
            if note and note not in notes:  # a table and a figure of one spec may share the paper's key
                notes.append(note)
        lines += [line for note in notes for line in (f"*Paper:* {note}", "")]
        lines += [block for block in report.markdown]
        lines.append("")
    path = out / "README.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(path, "\n".join(lines))
    summary = {
        "profile": profile,
        "commit": commit,
        "generated": generated,
        "devices": devices,
        "fingerprints": fingerprints,
        "datasets": dataset_origins(datasets),
        "specs": {
            r.spec.name: {"runs": r.seeds_found, "expected": r.seeds_expected, "skipped": r.skipped} for r in reports
        },
        # what the next reproduction's progress estimate prices a variant at before its first run (benchmark.work)
        "run_seconds": {
            r.spec.name: {k: round(v, 2) for k, v in r.run_seconds.items()} for r in reports if r.run_seconds
        },
    }
    atomic.write_text(out / "report.json", json.dumps(summary, indent=2) + "\n")
    return path


def dataset_origins(datasets: set[tuple[str, str]]) -> list[dict[str, Any]]:
    """Each (folder, fingerprint) the runs trained on, with how its ``dataset.yaml`` says it was made (the
    simulator's seed and counts fix its episode plan: what tells two draws from one draw on two machines);
    ``provenance`` is null where the folder is gone or does not say."""
    origins = []
    for folder, fingerprint in sorted(datasets):
        try:
            info = yaml.safe_load((Path(folder) / "dataset.yaml").read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError, UnicodeDecodeError):
            info = None
        provenance = info.get("provenance") if isinstance(info, dict) else None
        origins.append({"path": folder, "fingerprint": fingerprint, "provenance": provenance or None})
    return origins


def render_reproduction(
    specs: Sequence[ExperimentSpec],
    tracking_uri: str,
    profile: str,
    commit: str,
    out: Path,
    skipped: Mapping[str, str] | None = None,
) -> Path:
    """Render every spec's outputs and the index from MLflow alone; returns the index path. ``skipped``: the
    optional specs that cannot run under the profile, with why (the index says it where their tables would be)."""
    run_store = RunStore(tracking_uri, create=False)
    skipped = skipped or {}
    recorded = {spec.name: recorded_runs(run_store, spec, profile) for spec in specs if spec.name not in skipped}
    if recorded and not any(runs for grouped, _, _ in recorded.values() for runs in grouped.values()):
        # a mistyped store or profile would otherwise replace a finished report with empty tables
        others = sorted({r.data.tags.get("profile", "?") for name in recorded for r in run_store.finished_runs(name)})
        hint = f" (they have runs of profile {', '.join(map(repr, others))})" if others else ""
        raise ConfigError(
            f"{tracking_uri} has no finished runs of profile {profile!r} for {', '.join(recorded)}{hint}: nothing "
            f"rendered, nothing in {out} replaced"
        )
    for index in (out / "README.md", out / "report.json"):  # written last: a render cut short leaves no index
        index.unlink(missing_ok=True)
    paper = load_paper()
    reports = []
    for spec in specs:
        if spec.name in recorded:
            reports.append(render_spec(spec, run_store, profile, paper, out, recorded[spec.name]))
        else:
            reports.append(SpecReport(spec, skipped=skipped[spec.name]))
    return render_index(reports, out, profile, commit, paper)
