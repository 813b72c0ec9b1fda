"""``clue-ai bench compare``: two rendered reports' paired verdicts side by side, read from the CSVs render writes."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy.stats import norm

from benchmark.render.agreement import agreement, compare_reports, compare_rows, report_identity
from benchmark.render.stats import RowStats
from benchmark.render.tables import Table, TableRow, to_csv
from clue_ai.cli import main
from clue_ai.errors import ConfigError
from clue_ai.metrics import MeanStd


def _stats(delta: float | None, p_holm: float = 0.5, mde: float = 0.05) -> RowStats:
    if delta is None:
        return RowStats(n=100, value=0.7, ci_low=0.6, ci_high=0.8, is_reference=True)
    return RowStats(n=100, value=0.7 + delta, ci_low=0.6, ci_high=0.8, delta=delta, p=p_holm, p_holm=p_holm, mde=mde)


def _report(folder: Path, rows: dict[str, RowStats], device: str, fingerprint: str = "feed") -> Path:
    """A report folder as ``bench render`` writes it: the index's header and one identification table's CSV."""
    table_rows = [TableRow(label, {"f1": MeanStd(st.value, 0.05, 3)}, {}, 3, 3, st) for label, st in rows.items()]
    (folder / "tables").mkdir(parents=True)
    table = Table("modality_attention", "M", ["f1"], table_rows)
    (folder / "tables" / "modality_attention.csv").write_text(to_csv(table))
    (folder / "README.md").write_text(
        "# CLUE-AI reproduction report\n\nGenerated 2026-12-23 from runs recorded in MLflow, profile `standard`, "
        f"commit `abc123`, device {device}.\n\n- dataset fingerprint(s): `sha256:{fingerprint}`\n"
    )
    return folder


@pytest.mark.parametrize(
    ("a", "delta_a", "b", "delta_b", "expected"),
    [
        ("worse", -0.1, "worse", -0.08, "replicated"),
        ("better", 0.1, "worse", -0.1, "contradicted"),
        ("worse", -0.1, "not resolved", -0.02, "A only"),
        ("not resolved", -0.02, "better", 0.09, "B only, opposite sign"),
        ("not resolved", 0.01, "not resolved", -0.01, "neither"),
        ("worse", -0.1, "absent", float("nan"), "not comparable"),
    ],
)
def test_agreement_of_two_verdicts(a, delta_a, b, delta_b, expected):
    assert agreement(a, delta_a, b, delta_b) == expected


def test_compare_reads_what_render_writes_skips_the_reference_and_repeats(tmp_path):
    a = _report(
        tmp_path / "amx",
        {"full": _stats(None), "p": _stats(-0.12, 0.002), "a": _stats(-0.01), "v": _stats(-0.2, 0.001)},
        "cpu (Intel Xeon; bf16 units)",
    )
    b = _report(
        tmp_path / "avx2",
        {"full": _stats(None), "p": _stats(-0.03), "a": _stats(0.02), "att": _stats(0.01)},
        "cpu (AMD EPYC; no bf16 units)",
    )
    for report in (a, b):  # a table re-tabulating another's runs (time_elapsed) repeats its comparisons
        tables = report / "tables"
        (tables / "time_elapsed.csv").write_bytes((tables / "modality_attention.csv").read_bytes())
    comparison = compare_reports(a, b)
    assert set(comparison.table) == {"modality_attention"}
    by_row = dict(zip(comparison.variant, comparison.agreement, strict=True))
    assert by_row == {"p": "A only", "a": "neither", "v": "not comparable", "att": "not comparable"}
    p = comparison[comparison.variant == "p"].iloc[0]
    assert p.delta_a == pytest.approx(-12.0) and p.delta_b == pytest.approx(-3.0) and p.mde_b == pytest.approx(5.0)
    assert report_identity(b).device == "cpu (AMD EPYC; no bf16 units)"
    assert report_identity(b).fingerprints == "`sha256:feed`"


def test_cli_writes_markdown_and_csv_and_names_a_folder_that_is_not_a_report(tmp_path):
    a = _report(tmp_path / "a", {"full": _stats(None), "p": _stats(-0.12, 0.002)}, "cpu")
    b = _report(tmp_path / "b", {"full": _stats(None), "p": _stats(-0.1, 0.01)}, "cpu")
    out = tmp_path / "agreement.md"
    result = CliRunner().invoke(main, ["bench", "compare", str(a), str(b), "--out", str(out)])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert "| modality_attention | p | f1 | -12.0 | worse | -10.0 | worse | replicated |" in text
    assert "Counts: replicated 1, contradicted 0" in text
    assert pd.read_csv(out.with_suffix(".csv")).agreement.tolist() == ["replicated"]
    missing = CliRunner().invoke(main, ["bench", "compare", str(a), str(tmp_path / "nowhere")])
    assert missing.exit_code == 1
    assert "nowhere: not a report folder" in missing.output and "Traceback" not in missing.output


def test_a_csv_that_is_not_a_bench_table_is_named(tmp_path):
    a = _report(tmp_path / "a", {"full": _stats(None), "p": _stats(-0.12, 0.002)}, "cpu")
    b = _report(tmp_path / "b", {"full": _stats(None), "p": _stats(-0.1, 0.01)}, "cpu")
    (b / "tables" / "modality_attention.csv").write_text("label,score\nx,1\n")
    with pytest.raises(ConfigError, match=r"b/tables/modality_attention.csv: no 'variant'"):
        compare_reports(a, b)


def test_the_reports_difference_is_measured_in_their_own_standard_errors_and_pooled_for_independent_draws(tmp_path):
    rows_a = {"full": _stats(None), "p": _stats(-0.12, 0.002, mde=0.05), "a": _stats(-0.01, 0.6, mde=0.08)}
    rows_b = {"full": _stats(None), "p": _stats(-0.03, 0.3, mde=0.05), "a": _stats(-0.02, 0.5, mde=0.08)}
    a = _report(tmp_path / "seed0", rows_a, "cpu", fingerprint="draw0")
    b = _report(tmp_path / "seed1", rows_b, "cpu", fingerprint="draw1")
    tables = a / "tables"  # a table only one report holds: not comparable, and no number to pool
    (tables / "comparative.csv").write_bytes((tables / "modality_attention.csv").read_bytes())
    comparison = compare_reports(a, b, pool=True)
    only_a = comparison[comparison.table == "comparative"]
    assert set(only_a.agreement) == {"not comparable"} and only_a.z_between.isna().all()
    assert only_a.delta_pooled.isna().all() and set(only_a.verdict_pooled) == {""}
    comparison = comparison[comparison.table == "modality_attention"].set_index("variant")
    z_sum = norm.ppf(1 - 0.05 / 2 / 2) + norm.ppf(0.8)  # each table sized its MDEs at Holm's first step of 2 tests
    se_p, se_a = 5.0 / z_sum, 8.0 / z_sum
    p = comparison.loc["p"]
    assert p.se_a == pytest.approx(se_p) and p.z_between == pytest.approx(-9.0 / (np.sqrt(2) * se_p))
    assert p.p_between_holm < 0.05  # Holm's second step for "a": its own p
    assert comparison.loc["a"].p_between_holm == pytest.approx(2 * norm.sf(1.0 / (np.sqrt(2) * se_a)))
    assert p.delta_pooled == pytest.approx(-7.5) and p.se_pooled == pytest.approx(se_p / np.sqrt(2))
    assert p.mde_pooled == pytest.approx(5.0 / np.sqrt(2)) and p.verdict_pooled == "worse"
    pooled_a = comparison.loc["a"]
    assert pooled_a.delta_pooled == pytest.approx(-1.5) and pooled_a.verdict_pooled == "not resolved"
    assert pooled_a.p_pooled_holm == pytest.approx(2 * norm.sf(1.5 / (se_a / np.sqrt(2))))
    result = CliRunner().invoke(main, ["bench", "compare", str(a), str(b), "--pool"])
    assert result.exit_code == 0, result.output
    assert "| modality_attention | p | f1 | -12.0 | worse | -3.0 | not resolved (MDE 5.0) | A only | " in result.output
    assert "-3.92 (beyond noise) | -7.5 | worse |" in result.output and "**1** beyond noise" in result.output
    assert "| modality_attention | 6.5 | 6.5 | 4.6 |" in result.output  # the median MDEs: A, B, pooled


def test_pooling_one_dataset_twice_is_refused(tmp_path):
    a = _report(tmp_path / "a", {"full": _stats(None), "p": _stats(-0.12, 0.002)}, "cpu")
    b = _report(tmp_path / "b", {"full": _stats(None), "p": _stats(-0.1, 0.01)}, "cpu")
    assert "delta_pooled" not in compare_reports(a, b).columns  # without pooling, one dataset twice is fine
    result = CliRunner().invoke(main, ["bench", "compare", str(a), str(b), "--pool"])
    assert result.exit_code == 1 and "come from one dataset (`sha256:feed`)" in result.output


def _summary(folder: Path, fingerprint: str, seed: int | None) -> Path:
    """A report.json as render_index writes it, for a dataset simulated with ``seed`` (None: not simulated)."""
    provenance = None if seed is None else {"generator": "clue-ai-sim", "seed": seed, "counts": {"SAFE": 2}}
    dataset = {"path": f"data/{fingerprint}", "fingerprint": f"sha256:{fingerprint}", "provenance": provenance}
    summary = {"profile": "standard", "commit": "0123456789abcdef", "generated": "2026-12-24 00:00 UTC"}
    summary |= {"devices": ["cpu (AMD EPYC; no bf16 units)"], "fingerprints": [f"sha256:{fingerprint}"]}
    (folder / "report.json").write_text(json.dumps({**summary, "datasets": [dataset], "specs": {}}))
    return folder


def test_report_json_gives_the_identity_and_one_episode_plan_on_two_machines_is_not_pooled(tmp_path):
    rows = {"full": _stats(None), "p": _stats(-0.12, 0.002)}
    amx = _summary(_report(tmp_path / "amx", rows, "header device", fingerprint="amx"), "amx", seed=0)
    avx2 = _summary(_report(tmp_path / "avx2", rows, "header device", fingerprint="avx2"), "avx2", seed=0)
    other = _summary(_report(tmp_path / "seed1", rows, "header device", fingerprint="seed1"), "seed1", seed=1)
    identity = report_identity(avx2)
    assert identity.device == "cpu (AMD EPYC; no bf16 units)" and identity.commit == "0123456789ab"
    assert identity.fingerprints == "`sha256:avx2`"
    with pytest.raises(ConfigError, match="simulated from one episode plan"):
        compare_reports(amx, avx2, pool=True)
    assert compare_reports(avx2, other, pool=True).verdict_pooled.tolist() == ["worse"]
    (other / "report.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"seed1/report.json: not a report.json that bench render wrote \(KeyError"):
        report_identity(other)


def test_the_rows_own_values_name_the_one_row_that_moved_counted_once(tmp_path):
    """A reference that moved between two draws shifts every Δ of its table; the rows' own values say it was the
    reference, counted once however many tables hold its runs (under any label)."""

    def row(value: float, se: float, delta: float | None = None) -> RowStats:
        half = 1.959964 * se
        interval = {"ci_low": value - half, "ci_high": value + half}
        if delta is None:
            return RowStats(n=500, value=value, **interval, is_reference=True)
        return RowStats(n=500, value=value, **interval, delta=delta, p=0.01, p_holm=0.01, mde=0.05)

    rows_a = {"full": row(0.70, 0.01), "p": row(0.60, 0.01, -0.10), "a": row(0.65, 0.02, -0.05)}
    rows_b = {"full": row(0.80, 0.01), "p": row(0.61, 0.01, -0.19), "a": row(0.65, 0.02, -0.15)}
    a = _report(tmp_path / "seed0", rows_a, "cpu", fingerprint="draw0")
    b = _report(tmp_path / "seed1", rows_b, "cpu", fingerprint="draw1")
    for report, rows in ((a, rows_a), (b, rows_b)):  # the full model's runs again, as another table's reference
        renamed = [TableRow("square", {"f1": MeanStd(rows["full"].value, 0.05, 3)}, {}, 3, 3, rows["full"])]
        (report / "tables" / "audio_kernels.csv").write_text(to_csv(Table("audio_kernels", "K", ["f1"], renamed)))
    moved = compare_rows(a, b).set_index("variant")
    assert sorted(moved.index) == ["a", "p", "square"]  # "full" is the first table's "square" again: counted once
    assert moved.loc["square"].z == pytest.approx(-10.0 / np.sqrt(2), rel=1e-4) and moved.loc["square"].p_holm < 0.05
    assert moved.loc["square"].reference_a and not moved.loc["p"].reference_a
    assert moved.loc["a"].z == pytest.approx(0.0, abs=1e-6)  # the Δ moved by 10 points, the row did not
    assert moved.loc["p"].p_holm == pytest.approx(2 * 2 * norm.sf(1 / np.sqrt(2)), rel=1e-4)  # Holm, second of 3
    out = tmp_path / "agreement.md"
    result = CliRunner().invoke(main, ["bench", "compare", str(a), str(b), "--pool", "--out", str(out)])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert "**1** moved beyond noise" in text
    assert "Largest: audio_kernels / square (reference) f1 70.0 → 80.0 (z -7.07, beyond noise)" in text
    assert pd.read_csv(tmp_path / "agreement-rows.csv").variant.tolist() == ["square", "a", "p"]


def test_pooling_over_episodes_uses_each_reports_se_over_episodes_where_both_give_one(tmp_path):
    def tested(delta: float, se_episodes: float) -> RowStats:
        return replace(_stats(delta, 0.01, mde=0.05), se_episodes=se_episodes)

    a = _report(tmp_path / "seed0", {"full": _stats(None), "p": tested(-0.12, 0.03)}, "cpu", fingerprint="draw0")
    b = _report(tmp_path / "seed1", {"full": _stats(None), "p": tested(-0.03, 0.04)}, "cpu", fingerprint="draw1")
    pooled = compare_reports(a, b, pool=True).iloc[0]
    assert pooled.delta_pooled == pytest.approx(-7.5)  # the tests' weights (their MDEs are equal): the plain mean
    assert pooled.se_pooled_episodes == pytest.approx(np.hypot(3.0, 4.0) / 2)  # ½ Δ_a + ½ Δ_b over episodes
    assert pooled.p_pooled_episodes_holm == pytest.approx(2 * norm.sf(7.5 / 2.5))
    assert pooled.verdict_pooled_episodes == "worse"
    text = CliRunner().invoke(main, ["bench", "compare", str(a), str(b), "--pool"]).output
    assert "| pooled, over episodes |" in text and "**1** of 1 resolved." in text
    old = _report(tmp_path / "old", {"full": _stats(None), "p": _stats(-0.05, 0.01, mde=0.05)}, "cpu", "draw2")
    without = compare_reports(a, old, pool=True).iloc[0]  # rendered before the SE over episodes: none to pool
    assert without.verdict_pooled == "worse" and without.verdict_pooled_episodes == ""
    assert "over episodes" not in CliRunner().invoke(main, ["bench", "compare", str(a), str(old), "--pool"]).output
