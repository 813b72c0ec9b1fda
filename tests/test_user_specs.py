"""Spec files outside the suite are first class: validated under a profile, reproduced by path, given a reference row.

Also the benchmark layer's seams that make that so: one parameter precedence, the executors, and the
Method interface that keeps method knowledge out of ``benchmark/``.
"""

from __future__ import annotations

from concurrent.futures import Future
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from benchmark.executors import DaskExecutor, InlineExecutor, LocalProcessPool, run_executor
from benchmark.render.report import render_spec
from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec, Profile, load_spec, merged_params, suite_specs
from clue_ai.cli import main
from clue_ai.methods import get_method

PLUGINS_ONLY = {
    "name": "plugins_only",
    "title": "Two baselines, no CLUE-AI",
    "method": "ipca-hmm",
    "variants": [
        {"label": "two components", "params": {"n_components": 2}},
        {"label": "four components", "params": {"n_components": 4}},
        {"label": "Violet-LSTM", "method": "violet-lstm"},
    ],
    "outputs": [{"kind": "table", "name": "plugins_only"}],
}


def _spec(**changes) -> ExperimentSpec:
    return ExperimentSpec.model_validate({**PLUGINS_ONLY, **changes})


def _write(path: Path, content: dict) -> Path:
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def test_validate_under_a_profile_names_the_profile_file_once_for_its_typo(tmp_path):
    spec = _write(tmp_path / "mine.yaml", PLUGINS_ONLY)
    profile = _write(tmp_path / "typo-profile.yaml", {"params": {"ipca-hmm": {"n_componets": 3}}})
    alone = CliRunner().invoke(main, ["bench", "validate", str(spec)])
    assert alone.exit_code == 0 and "ok: 1 spec(s) valid" in alone.output
    scaled = CliRunner().invoke(main, ["bench", "validate", str(spec), "--profile", str(profile)])
    assert scaled.exit_code == 1
    assert f"profile file {profile}: params.ipca-hmm: unknown parameter(s) ['n_componets']" in scaled.output
    assert "1 problem(s)" in scaled.output  # two ipca-hmm variants, one typo


def test_the_suite_specs_are_valid_under_every_suite_profile():
    for profile in ("quick", "paper"):
        result = CliRunner().invoke(main, ["bench", "validate", *suite_specs(), "--profile", profile])
        assert result.exit_code == 0, result.output


def test_reproduce_only_takes_a_spec_file_and_refuses_what_is_neither(tmp_path, monkeypatch):
    spec = _write(tmp_path / "mine.yaml", PLUGINS_ONLY)
    ran: list[tuple[list[str], Path]] = []
    monkeypatch.setattr("benchmark.render.report.render_reproduction", lambda *a: tmp_path / "README.md")
    monkeypatch.setattr(
        "clue_ai.cli.bench._run", lambda specs, options, report: ran.append(([s.name for s in specs], report)) or True
    )
    result = CliRunner().invoke(main, ["reproduce", "--only", str(spec), "--only", "noise", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert ran == [(["plugins_only", "noise"], tmp_path / "report.json")]  # the report it renders over prices it
    refused = CliRunner().invoke(main, ["reproduce", "--only", str(tmp_path / "missing.yaml")])
    assert refused.exit_code == 1 and "neither a spec file nor one of the suite's specs" in refused.output


def test_the_reference_row_is_the_key_else_the_natural_reference_else_the_first_variant():
    labels = [v["label"] for v in PLUGINS_ONLY["variants"]]
    assert _spec().reference_among(labels) == ("two components", "reference: the first variant")
    assert _spec(reference="Violet-LSTM").reference_among(labels) == ("Violet-LSTM", None)
    with_clue_ai = _spec(variants=[*PLUGINS_ONLY["variants"], {"label": "CLUE-AI", "method": "clue-ai"}])
    assert with_clue_ai.reference_among([*labels, "CLUE-AI"]) == (
        "CLUE-AI",
        "reference: the first clue-ai variant without overrides",
    )
    assert with_clue_ai.reference_among(labels[1:]) == ("four components", "reference: the first variant")


def _run(run_id: str, label: str, seed: int, f1: float, csv: bytes) -> SimpleNamespace:
    tags = {"profile": "quick", "variant": label, "variant_hash": label, "seed": str(seed), "seeds_planned": "2"}
    metrics = {"precision": f1, "recall": f1, "f1": f1}
    return SimpleNamespace(
        info=SimpleNamespace(run_id=run_id, start_time=seed, end_time=seed + 1000),  # ms, as MLflow's RunInfo
        data=SimpleNamespace(tags=tags, metrics=metrics, params={"dataset_path": "data/sim-quick"}),
        csv=csv,
    )


class _Recorded:
    """The part of :class:`benchmark.tracking.RunStore` the renderer reads, over runs made here."""

    def __init__(self, runs: list[SimpleNamespace]):
        self.runs = {run.info.run_id: run for run in runs}

    def finished_runs(self, experiment: str) -> list:
        return list(self.runs.values())

    def read_artifact(self, run_id: str, name: str) -> bytes:
        return self.runs[run_id].csv


def _predictions(rng: np.random.Generator, accuracy: float) -> bytes:
    rows = ["noise_p,episode,label,predicted,p_A,p_B"]
    for k in range(30):
        label = "AB"[k % 2]
        predicted = label if rng.random() < accuracy else "AB"[(k + 1) % 2]
        rows.append(f"0.0,ep{k},{label},{predicted},0.5,0.5")
    return ("\n".join(rows) + "\n").encode()


def test_a_plugin_only_spec_renders_its_first_variant_as_the_reference_and_says_why(tmp_path):
    spec = load_spec(_write(tmp_path / "mine.yaml", PLUGINS_ONLY))
    rng = np.random.default_rng(0)
    runs = [
        _run(f"{label}-{seed}", label, seed, accuracy, _predictions(rng, accuracy))
        for label, accuracy in (("two components", 0.9), ("four components", 0.5), ("Violet-LSTM", 0.85))
        for seed in range(2)
    ]
    report = render_spec(spec, _Recorded(runs), "quick", {}, tmp_path / "reports")
    (markdown,) = report.markdown
    assert "| two components |" in markdown and markdown.count("| reference |") == 1
    assert "*Paired tests against **two components** (reference: the first variant; same splits and seeds" in markdown
    assert (tmp_path / "reports" / "tables" / "plugins_only.csv").read_text().count(",reference,\n") == 1


def test_parameters_merge_spec_then_profile_then_variant():
    spec = _spec(params={"n_iter": 5, "n_components": 3, "audio_weight": 0.5})
    profile = Profile(params={"ipca-hmm": {"n_iter": 7, "n_components": 6}, "violet-lstm": {"epochs": 1}})
    first, _, violet = spec.variants
    assert merged_params(spec, first, profile) == {"n_iter": 7, "n_components": 2, "audio_weight": 0.5}
    assert merged_params(spec, first) == {"n_iter": 5, "n_components": 2, "audio_weight": 0.5}
    assert merged_params(spec, violet, profile) == {"n_iter": 5, "n_components": 3, "audio_weight": 0.5, "epochs": 1}


def test_the_method_says_its_epochs_reference_and_random_weight_fallback():
    clue_ai, ipca_hmm, violet = (get_method(name) for name in ("clue-ai", "ipca-hmm", "violet-lstm"))
    assert clue_ai.natural_reference and not ipca_hmm.natural_reference and not violet.natural_reference
    assert clue_ai(epochs=3).epochs == 3 and violet(epochs=4).epochs == 4 and ipca_hmm().epochs is None
    random = {"backbone": "vgg16", "weights": "random"}
    assert clue_ai().falls_back_to_random_weights(random)
    assert not clue_ai(pretrained="random").falls_back_to_random_weights(random)
    assert not clue_ai().falls_back_to_random_weights({"backbone": "vgg16", "weights": "IMAGENET1K_V1"})


def _fails() -> None:
    raise ValueError("one bad run")


def test_the_inline_executor_runs_at_once_and_keeps_a_failure_in_its_future():
    executor = InlineExecutor()
    done = executor.submit(sum, [1, 2])
    failed = executor.submit(_fails)
    assert isinstance(done, Future) and done.done() and done.result() == 3
    assert isinstance(failed.exception(), ValueError)


@pytest.mark.parametrize(
    ("settings", "kind", "capacity"),
    [
        ({}, InlineExecutor, 1),
        ({"workers": 3}, LocalProcessPool, 3),
        ({"executor": "dask", "workers": 2}, DaskExecutor, 2),
    ],
)
def test_the_options_choose_the_executor(settings, kind, capacity):
    executor = run_executor(BenchOptions(**settings))
    assert isinstance(executor, kind) and executor.capacity == capacity
    executor.close()  # nothing was started: nothing to stop


@pytest.mark.parametrize(
    ("levels", "accepted"),
    [([0.0, 0.05, 0.1], True), ([0.0, 0.12, 0.125], False), ([0.1, 0.2], False), ([0.0, 0.2, 0.2], False)],
)
def test_noise_levels_are_distinct_hundredths_from_0_and_their_rows_are_named_exactly(levels, accepted):
    """0.12 and 0.125 would share their MLflow metrics (``noise_0.12``), and 0.05 read "p = 0.1" in its table."""
    from benchmark.records import noise_key, noise_label
    from benchmark.spec import checked_noise_levels

    if not accepted:
        with pytest.raises(ValueError, match="distinct hundredths"):
            checked_noise_levels(levels)
        return
    assert checked_noise_levels(levels) == levels
    assert [noise_label(p) for p in levels] == ["p = 0.0", "p = 0.05", "p = 0.1"]
    assert len({noise_key(p) for p in levels}) == 3
