"""benchmark.perf: the whole-job breakdown from MLflow records, the GPU check's projection and its dry run."""

from __future__ import annotations

import time

import pytest

from benchmark.perf import gpu_check
from benchmark.perf.job import job_phases, markdown, simulation_span
from benchmark.tracking import RunStore


def record(run_store: RunStore, experiment: str, parent: str, metrics: dict, tags: dict) -> None:
    base = {"profile": "quick", "git_commit": "abc", "spec": "feature_extraction", "method": "clue-ai"}
    with run_store.child_run(experiment, parent, "run", {**base, **tags}) as run_id:
        run_store.log(run_id, params={"params.epochs": "2", "test_noise": "[0.0]"}, metrics=metrics)
        time.sleep(0.2)


@pytest.fixture
def store(tmp_path) -> str:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    run_store = RunStore(uri)
    experiment = run_store.experiment_id("feature_extraction")
    parent = run_store.parent_run_id(experiment, "v", "VGG16", {"profile": "quick"})
    metrics = {"fit_seconds": 0.02, "extract_seconds": 1.0, "train_seconds": 2.0, "test_seconds": 0.5}
    record(run_store, experiment, parent, {**metrics, "train_seconds": 99.0}, {"git_commit": "old"})  # earlier
    record(run_store, experiment, parent, {**metrics, "train_episodes": 4, "test_episodes": 2}, {})
    record(run_store, experiment, parent, {**metrics, "extract_seconds": 0.0, "train_seconds": 3.0}, {})
    record(run_store, experiment, parent, metrics, {"copied_from": "x"})  # copied: counted, not costed
    record(run_store, experiment, parent, {**metrics, "train_seconds": 99.0}, {"profile": "paper"})  # other profile
    return uri


def test_the_last_reproduction_is_broken_down_by_phase(store, tmp_path):
    dataset = tmp_path / "ds"
    (dataset / "ep0").mkdir(parents=True)
    (dataset / "ep0" / "frames.npy").write_bytes(b"x")
    time.sleep(0.05)
    (dataset / "dataset.yaml").write_text("name: x\n")
    job = job_phases(store, "quick", dataset, render=False)
    assert job["runs"] == 3 and job["executed"] == 2 and job["copied"] == 1 and job["git_commit"] == "abc"
    phases = job["phases"]
    assert phases["extraction"] == pytest.approx(1.0) and phases["training"] == pytest.approx(5.0)
    assert 0.3 < phases["evaluation"] < 10  # two run durations (>= 0.2 s each) minus fit_seconds
    assert phases["simulation"] == pytest.approx(simulation_span(dataset)) and phases["simulation"] > 0
    assert phases["rendering"] is None
    text = "\n".join(markdown(job))
    assert "| training | 5.0 |" in text and "rendering | — |" in text
    assert job["workers_busy"] is None and "busy" not in text  # the runs do not say how many workers ran them


def test_runs_one_after_another_on_two_workers_kept_them_at_most_half_busy(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    run_store = RunStore(uri)
    experiment = run_store.experiment_id("feature_extraction")
    parent = run_store.parent_run_id(experiment, "v", "VGG16", {"profile": "quick"})
    for _ in range(3):
        record(run_store, experiment, parent, {"fit_seconds": 0.1}, {"workers": "2"})
    job = job_phases(uri, "quick", render=False)
    assert 0.1 < job["workers_busy"] <= 0.5  # one run at a time: one of the two workers idle throughout
    assert f"their workers busy {job['workers_busy']:.1%} of it" in "\n".join(markdown(job))


def test_no_records_says_so(tmp_path):
    job = job_phases(f"sqlite:///{tmp_path / 'empty.db'}", "quick", render=False)
    assert job["runs"] == 0 and "No finished `quick` runs" in "\n".join(markdown(job))


def test_the_projection_scales_measured_costs_to_the_paper_profile():
    from benchmark.plan import RunConfig

    def run(backbone: str, seed: int, epochs: int = 40) -> RunConfig:
        params = {"backbone": backbone, "pooling": "auto", "epochs": epochs}
        return RunConfig(spec_name="s", variant=backbone, method="clue-ai", params=params, seed=seed, dataset_path="d",
                         dataset_fingerprint="f", test_size=0.2, preprocess={}, test_noise=[0.0, 0.5],
                         profile="paper")  # fmt: skip

    cost = {"extract_per_train_episode": 0.1, "train_per_epoch_episode": 0.01, "eval_per_test_episode_level": 0.02}
    costs = {("clue-ai", "vgg16", "auto"): cost}
    runs = [run("vgg16", 0), run("vgg16", 0), run("vgg16", 1), run("alexnet", 0)]  # a duplicate config counts once
    projected = gpu_check.project(costs, runs, simulation_per_episode=2.0, render_seconds=5.0)
    phases = projected["phases"]
    assert projected["unique_runs"] == 3 and projected["costed_by_fallback"] == ["clue-ai/alexnet/auto"]
    assert phases["simulation"] == pytest.approx(2.0 * 249)
    assert phases["training"] == pytest.approx(3 * 0.01 * 40 * 249 * 0.8)
    assert phases["evaluation"] == pytest.approx(3 * 0.02 * 249 * 0.2 * 2)
    assert phases["extraction"] == pytest.approx(2 * 0.1 * 249)  # once per backbone, not per seed
    assert projected["seconds"] == pytest.approx(sum(phases.values()))


def test_without_cuda_only_a_dry_run_goes_on(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert gpu_check.main(["--out", str(tmp_path / "gpu.md")]) == 1
    assert not (tmp_path / "gpu.md").exists()


@pytest.mark.slow
def test_the_dry_run_writes_a_marked_report(tmp_path):
    out = tmp_path / "reports" / "gpu.md"
    assert gpu_check.main(["--dry-run", "--out", str(out), "--workdir", str(tmp_path / "work")]) == 0
    text = out.read_text()
    assert text.startswith("# GPU check — DRY RUN")
    for phase in ("simulation", "extraction", "training", "evaluation", "rendering"):
        assert f"| {phase} |" in text
    assert "projected whole paper profile" in text and "2 runs executed" in text


def test_a_partial_perf_run_refuses_to_drop_what_an_earlier_run_measured(tmp_path, capsys):
    from benchmark.perf.model import main

    (tmp_path / "perf.json").write_text('{"backbones": [], "job": {"runs": 0}}')
    with pytest.raises(SystemExit) as stopped:  # before measuring anything
        main(["--sections", "job", "--out", str(tmp_path)])
    assert stopped.value.code == 2
    assert "holds the sections ['extraction'] of an earlier run" in capsys.readouterr().err
    assert (tmp_path / "perf.json").read_text() == '{"backbones": [], "job": {"runs": 0}}'


def test_without_bf16_units_only_fp32_is_measured_and_the_report_says_what_was_not(tmp_path, monkeypatch, capsys):
    from benchmark.perf import limits, model, native
    from clue_ai.features import backbones

    monkeypatch.setattr(backbones, "cpu_bf16_units", lambda: ())  # the AVX2 kind: torch would emulate bf16
    asked = []
    monkeypatch.setattr(limits, "gemm_gflops", lambda precision="fp32", **_: asked.append(precision) or 100.0)
    monkeypatch.setattr(limits, "stream_gb_per_s", lambda **_: 10.0)
    monkeypatch.chdir(tmp_path)  # no ./mlflow.db: the job section says so without opening a store
    results = model.main(["--sections", "job,f1", "--out", str(tmp_path / "perf")])
    assert set(asked) == {"fp32"} and "f1" not in results and results["auto_precision"] == "fp32"
    assert results["skipped"] == [native.SKIPPED_WITHOUT_BF16["limits"], native.SKIPPED_WITHOUT_BF16["f1"]]
    report = (tmp_path / "perf" / "perf.md").read_text()
    assert "| GEMM bf16 (4096², torch.matmul) | — | — |" in report and "**Not measured on this CPU**: " in report
    assert "skipping the bf16 GEMM limit" in capsys.readouterr().err  # progress, as it goes
    assert native.extraction_rows("compiled") == (["fp32", "fp32_compiled"], "fp32_compiled")
    assert native.extraction_rows("eager") == (["fp32"], "fp32")


def test_the_bf16_rows_are_measured_with_bf16_units_and_the_targets_read_on_auto_s_row(monkeypatch):
    from benchmark.perf import model, native
    from clue_ai.features import backbones

    monkeypatch.setattr(backbones, "cpu_bf16_units", lambda: ("amx_bf16",))
    assert native.extraction_rows("compiled") == (["fp32", "bf16", "bf16_compiled"], "bf16_compiled")
    assert native.skipped(list(model.SECTIONS)) == []
    rate = {"frames_per_s": 30.0, "gflop_per_s": 900.0, "gemm_gflop_per_s": 1000.0, "fraction_of_gemm": 0.9}
    row = {"backbone": "vgg16", "batch": 16, "frames": 32, "default": "fp32_compiled", "fp32": rate}
    row["fp32_compiled"] = {**rate, "speedup": 1.0, "relative_error": 0.0}
    results = {"backbones": [row], "load_start": "0.5 0.5 0.5", "load_end": "1.0 1.0 1.0", "skipped": ["x"]}
    results |= {"machine": "x86_64", "threads": 2, "torch": "2", "cpu_bf16_units": [], "auto_precision": "fp32"}
    results["limits"] = results["limits_end"] = {"gemm_fp32_gflop_per_s": 1000.0, "stream_gb_per_s": 10.0}
    results["targets_met"] = model.verdicts(results)  # as on the AVX2 kind, where auto's row is fp32 compiled
    report = model.markdown(results)
    assert "| VGG16 fp32 extraction (compiled) ≥ 80 % of the fp32 GEMM rate | 90% | yes |" in report
    assert "| vgg16 | 16 | fp32 | **compiled** (default) | 30.0 |" in report


def test_seeds_together_are_timed_against_alone_and_the_roofline():
    from benchmark.perf.model import verdicts
    from benchmark.perf.together import fits_together
    from benchmark.perf.together import markdown as together_markdown

    limits = {"gemm_fp32_gflop_per_s": 100.0, "stream_gb_per_s": 10.0}
    rows = fits_together(2, 1, 1, limits, configs={"tiny": (6, 4, 8)})
    assert [(r["profile"], r["streams"]) for r in rows] == [("tiny", "full model"), ("tiny", "vision alone")]
    for row in rows:
        assert row["steps"] == 2 and row["alone_s"] > 0 and row["together_s"] > 0
        assert row["speedup"] == pytest.approx(row["alone_s"] / row["together_s"])
        roof = row["roofline"]
        assert roof["gflop"] > 0 and roof["memory_s"] == pytest.approx(36 * roof["parameters"] / 1e9 / 10.0)
    full, vision = (r["roofline"]["parameters"] for r in rows)
    assert full > vision  # the audio and gripper stages are in the full model only
    text = "\n".join(together_markdown(rows))
    assert f"**{rows[0]['speedup']:.2f}×**" in text
    met = verdicts({"together": rows})
    assert set(met) == {"together_tiny_full model", "together_tiny_vision alone"}
