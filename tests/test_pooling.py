"""``clue-ai bench pool``: the paired tests of several independent draws' reports combined, read from their CSVs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy.stats import chi2, norm

from benchmark.render.agreement import compare_reports
from benchmark.render.pooling import pool_reports
from benchmark.render.stats import RowStats, holm
from clue_ai.cli import main
from clue_ai.errors import ConfigError
from tests.test_report_agreement import _report, _stats

Z_SUM = norm.ppf(1 - 0.05 / 2 / 2) + norm.ppf(0.8)  # the MDEs below are sized at Holm's first step of 2 tests


def _tested(delta: float, mde: float, se_episodes: float = float("nan"), p_holm: float = 0.01) -> RowStats:
    return replace(_stats(delta, p_holm, mde=mde), se_episodes=se_episodes)


def _draws(tmp_path, rows_by_draw):
    return [
        _report(tmp_path / f"seed{k}", {"full": _stats(None), **rows}, "cpu", fingerprint=f"draw{k}")
        for k, rows in enumerate(rows_by_draw)
    ]


def test_three_draws_are_weighted_by_their_tests_and_their_spread_is_cochrans_q(tmp_path):
    folders = _draws(
        tmp_path,
        [
            {"p": _tested(-0.12, 0.05, 0.03), "a": _tested(-0.01, 0.08, 0.04)},
            {"p": _tested(-0.03, 0.05, 0.04), "a": _tested(-0.02, 0.08, 0.04)},
            {"p": _tested(-0.06, 0.10, 0.05), "a": _tested(0.05, 0.08, 0.04)},
        ],
    )
    pooled = pool_reports(folders).set_index("variant")
    se = np.array([5.0, 5.0, 10.0]) / Z_SUM
    weight = 1 / se**2
    delta = np.array([-12.0, -3.0, -6.0])
    mean = (weight * delta).sum() / weight.sum()
    p = pooled.loc["p"]
    assert p.draws == 3 and p.delta_pooled == pytest.approx(mean)
    assert p.se_pooled == pytest.approx(1 / np.sqrt(weight.sum()))
    assert p.q_between == pytest.approx((weight * (delta - mean) ** 2).sum()) and p.q_df == 2
    share = weight / weight.sum()  # over episodes: the same Δ, each draw's SE over its episodes
    assert p.se_pooled_episodes == pytest.approx(np.sqrt(((share * [3.0, 4.0, 5.0]) ** 2).sum()))
    a = pooled.loc["a"]  # equal weights: the plain mean, and Holm's second step its own p
    assert a.delta_pooled == pytest.approx(2 / 3) and a.verdict_pooled == "not resolved"
    assert a.p_pooled_holm == pytest.approx(2 * norm.sf((2 / 3) / (8 / Z_SUM / np.sqrt(3))))
    q_p = chi2.sf(pooled.q_between.to_numpy(), 2)  # each comparison's χ² p, Holm over the page's two
    assert pooled.p_between_holm.tolist() == pytest.approx(holm(list(q_p)))
    assert pooled.p_between_holm.min() == pytest.approx(2 * q_p.min())


def test_a_comparison_is_pooled_over_the_draws_that_tested_it_at_least_two(tmp_path):
    folders = _draws(tmp_path, [{"p": _tested(-0.12, 0.05)}, {"p": _tested(-0.03, 0.05)}, {"p": _tested(-0.09, 0.05)}])
    for folder in folders[:2]:  # a table two of the three hold, and one only the first holds
        (folder / "tables" / "comparative.csv").write_bytes((folder / "tables" / "modality_attention.csv").read_bytes())
    (folders[0] / "tables" / "noise.csv").write_bytes((folders[0] / "tables" / "modality_attention.csv").read_bytes())
    pooled = pool_reports(folders).set_index("table")
    assert pooled.loc["modality_attention"].draws == 3
    assert pooled.loc["comparative"].draws == 2 and pooled.loc["comparative"].delta_pooled == pytest.approx(-7.5)
    assert pooled.loc["noise"].draws == 1 and np.isnan(pooled.loc["noise"].delta_pooled)
    assert pooled.loc["noise"].verdict_pooled == "" and np.isnan(pooled.loc["noise"].q_between)


def test_two_draws_pool_as_bench_compare_does_and_their_q_is_its_z_squared(tmp_path):
    folders = _draws(tmp_path, [{"p": _tested(-0.12, 0.05, 0.03)}, {"p": _tested(-0.03, 0.05, 0.04)}])
    pooled, compared = pool_reports(folders).iloc[0], compare_reports(*folders, pool=True).iloc[0]
    for column in ("delta_pooled", "se_pooled", "mde_pooled", "se_pooled_episodes", "p_pooled_episodes_holm"):
        assert pooled[column] == pytest.approx(compared[column])
    assert pooled.verdict_pooled == compared.verdict_pooled == "worse"
    assert pooled.q_between == pytest.approx(compared.z_between**2)


def test_the_cli_writes_the_page_and_its_csv_and_refuses_what_is_not_independent_draws(tmp_path):
    rows = [{"p": _tested(-0.12, 0.05, 0.03)}, {"p": _tested(-0.03, 0.05, 0.04, p_holm=0.3)}]
    folders = _draws(tmp_path, [*rows, {"p": _tested(-0.12, 0.05, 0.03)}])
    out = tmp_path / "pooled.md"
    result = CliRunner().invoke(main, ["bench", "pool", *map(str, folders), "--out", str(out)])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert text.startswith("# 3 independent draws, pooled") and "- **C**: `" in text
    assert "| modality_attention | p | f1 | -12.0, worse | -3.0 | -12.0, worse |" in text
    assert "| pooled, over episodes |" in text and "Q = " in text
    assert pd.read_csv(out.with_suffix(".csv")).draws.tolist() == [3]
    one = CliRunner().invoke(main, ["bench", "pool", str(folders[0])])
    assert one.exit_code == 1 and "at least 2 reports" in one.output and "Traceback" not in one.output
    twice = CliRunner().invoke(main, ["bench", "pool", str(folders[0]), str(folders[1]), str(folders[0])])
    assert twice.exit_code == 1 and "one report named twice" in twice.output
    same = _report(tmp_path / "again", {"full": _stats(None), "p": _tested(-0.1, 0.05)}, "cpu", fingerprint="draw1")
    with pytest.raises(ConfigError, match="come from one dataset"):
        pool_reports([folders[0], folders[1], same])
    assert CliRunner().invoke(main, ["bench", "pool", "--help"]).exit_code == 0
