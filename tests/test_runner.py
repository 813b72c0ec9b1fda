"""The benchmark runner end to end at tiny size, through a real MLflow server on loopback."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from mlflow.tracking import MlflowClient

from benchmark.plan import plan
from benchmark.records import run_seconds
from benchmark.render.readback import report_identity
from benchmark.runner import run_specs
from benchmark.settings import BenchOptions
from benchmark.spec import load_spec, suite_specs
from benchmark.threads import default_threads
from benchmark.work import reported_costs
from clue_ai.cli import main
from clue_ai.machine import cpu_description
from tests.conftest import make_episode, write_dataset

CLASSES = ["SAFE", "LOC", "OTA"]


@pytest.fixture(scope="module")
def tiny_setup(tmp_path_factory) -> dict[str, Path]:
    """A 12-episode dataset, a profile naming it, and a two-variant IPCA-HMM spec with test noise."""
    root = tmp_path_factory.mktemp("bench")
    episodes = [
        make_episode(f"{label.lower()}-{k}", label, seed=100 * i + k, n_frames=5, size=(40, 40))
        for i, label in enumerate(CLASSES)
        for k in range(4)
    ]
    for episode in episodes:  # one visual cue per class so the method has something to learn
        episode.frames[:, :, :, CLASSES.index(episode.label)] = 250
    write_dataset(root / "data" / "tiny", episodes, classes=CLASSES)
    profile = {"seeds": 2, "datasets": {"tiny": {"path": "tiny"}}}
    (root / "profile.yaml").write_text(yaml.safe_dump(profile))
    spec = {
        "name": "tiny_hmm",
        "title": "Tiny IPCA-HMM comparison",
        "dataset": "tiny",
        "seeds": 3,
        "test_size": 0.34,
        "method": "ipca-hmm",
        "params": {"audio_weight": 0.0, "n_iter": 5},
        "preprocess": {"sample_hz": 1.0},
        "test_noise": [0.0, 0.5],
        "variants": [
            {"label": "two components", "params": {"n_components": 2}},
            {"label": "four components", "params": {"n_components": 4}},
        ],
        "outputs": [
            {"kind": "table", "name": "tiny_table", "metrics": ["precision", "recall", "f1"]},
            {"kind": "confusion", "name": "tiny_confusion"},
            {"kind": "noise_bars", "name": "tiny_noise", "variants": ["four components", "two components"]},
            {"kind": "metric_bars", "name": "tiny_bars"},
            {"kind": "table", "name": "tiny_times", "metrics": ["train_seconds", "test_seconds"]},
        ],
    }
    (root / "tiny_hmm.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    return {"root": root, "spec": root / "tiny_hmm.yaml", "profile": root / "profile.yaml", "data": root / "data"}


def _args(setup, uri: str, *extra: str) -> list[str]:
    return [
        "--profile", str(setup["profile"]), "--tracking-uri", uri,
        "--data-dir", str(setup["data"]), "--cache-dir", str(setup["root"] / "cache"), *extra,
    ]  # fmt: skip


def _seed_runs(uri: str, experiment: str, status: str | None = None) -> list:
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    condition = "tags.role = 'seed'" + (f" and attributes.status = '{status}'" if status else "")
    return list(client.search_runs([exp.experiment_id], filter_string=condition, max_results=1000))


def test_validate_lists_every_problem(tmp_path):
    bad = {
        "name": "Bad Name",
        "title": "t",
        "method": "no-such-method",
        "test_noise": [1.5],
        "variants": [{"label": "a"}, {"label": "a"}],
    }
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    result = CliRunner().invoke(main, ["bench", "validate", str(tmp_path / "bad.yaml")])
    assert result.exit_code == 1
    assert "name: String should match pattern" in result.output
    assert "test_noise" in result.output and "duplicate variant labels ['a']" in result.output
    params = {"name": "p", "title": "t", "method": "ipca-hmm", "variants": [{"label": "x", "params": {"colour": 1}}]}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    result = CliRunner().invoke(main, ["bench", "validate", str(tmp_path / "params.yaml")])
    assert result.exit_code == 1 and "variant 'x': ipca-hmm: unknown parameter(s) ['colour']" in result.output
    (tmp_path / "method.yaml").write_text(yaml.safe_dump({**params, "method": "nope", "variants": [{"label": "x"}]}))
    result = CliRunner().invoke(main, ["bench", "validate", str(tmp_path / "method.yaml")])
    assert "unknown method 'nope'; registered methods:" in result.output


def test_suite_specs_are_valid():
    result = CliRunner().invoke(main, ["bench", "validate", *suite_specs()])
    assert result.exit_code == 0, result.output


def test_tiny_reproduction_through_mlflow_server(tiny_setup, mlflow_server, tmp_path):
    runner = CliRunner()
    first = runner.invoke(main, ["--quiet", "bench", "run", str(tiny_setup["spec"]), *_args(tiny_setup, mlflow_server)])
    assert first.exit_code == 0, first.output
    assert "4 runs planned, 0 already recorded, 0 copied from other specs, 4 executed, 0 failed" in first.output

    runs = _seed_runs(mlflow_server, "tiny_hmm", "FINISHED")
    assert len(runs) == 4 and len({r.data.tags["config_hash"] for r in runs}) == 4
    client = MlflowClient(mlflow_server)
    parents = {r.data.tags["mlflow.parentRunId"] for r in runs}
    assert len(parents) == 2
    for run in runs:
        assert {"precision", "recall", "f1", "accuracy", "noise_0.50/f1", "test_seconds", "f1_SAFE"} <= set(
            run.data.metrics
        )
        assert run.data.params["params.n_components"] in {"2", "4"}
        assert run.data.tags["dataset_fingerprint"].startswith("sha256:")
        assert {"git_commit", "clue_ai_version", "profile", "device", "weights_provenance"} <= set(run.data.tags)
        assert run.data.tags["workers"] == "1" and run.data.tags["threads"] == str(default_threads(1))
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"confusion.json", "predictions.csv"} <= artifacts

    again = runner.invoke(main, ["--quiet", "bench", "run", str(tiny_setup["spec"]), *_args(tiny_setup, mlflow_server)])
    assert "4 runs planned, 4 already recorded, 0 copied from other specs, 0 executed" in again.output
    assert len(_seed_runs(mlflow_server, "tiny_hmm")) == 4

    outputs = []
    elsewhere = {**tiny_setup, "data": tmp_path / "no-data-here"}  # rendering reads MLflow only
    for name in ("one", "two"):
        out = tmp_path / name
        rendered = runner.invoke(
            main, ["bench", "render", str(tiny_setup["spec"]), "--out", str(out), *_args(elsewhere, mlflow_server)]
        )
        assert rendered.exit_code == 0, rendered.output
        outputs.append(out)
    for table in (
        "tiny_table.md",
        "tiny_table.csv",
        "tiny_table.tex",
        "tiny_noise.md",
        "tiny_noise_two_components.csv",
    ):
        assert (outputs[0] / "tables" / table).read_text() == (outputs[1] / "tables" / table).read_text()
    for figure in ("tiny_confusion.png", "tiny_noise.png", "tiny_bars.png"):
        assert (outputs[0] / "figures" / figure).stat().st_size > 1000
    table = (outputs[0] / "tables" / "tiny_table.md").read_text()
    assert "two components" in table and "2/2" in table
    for name, variant in (("tiny_noise", "four components"), ("tiny_noise_two_components", "two components")):
        noise = (outputs[0] / "tables" / f"{name}.md").read_text()  # each variant's levels against its own p = 0
        assert "| p = 0.0 |" in noise and "| p = 0.5 |" in noise and noise.count("| reference |") == 1
        assert f"({variant})" in (outputs[0] / "tables" / f"{name}.tex").read_text()
    index = (outputs[0] / "README.md").read_text()
    assert "Tiny IPCA-HMM comparison" in index and "simulated" in index
    assert f"*Timed on cpu with {default_threads(1)} thread(s) per run, one run at a time." in index  # timing table
    assert index.count("*Timed on") == 1


def test_render_names_a_profile_file_one_way_and_refuses_when_none_of_the_runs_are_its(
    tiny_setup, mlflow_server, tmp_path, monkeypatch
):
    runner = CliRunner()
    recorded = runner.invoke(
        main, ["--quiet", "bench", "run", str(tiny_setup["spec"]), *_args(tiny_setup, mlflow_server)]
    )
    assert recorded.exit_code == 0, recorded.output
    monkeypatch.chdir(tiny_setup["root"])  # the same profile file, now given by a relative path
    relative = [a if a != str(tiny_setup["profile"]) else "profile.yaml" for a in _args(tiny_setup, mlflow_server)]
    same = runner.invoke(main, ["bench", "render", str(tiny_setup["spec"]), "--out", str(tmp_path / "a"), *relative])
    assert same.exit_code == 0 and "4/4 runs recorded" in (tmp_path / "a" / "README.md").read_text()
    assert "no runs recorded" not in same.stderr
    (tmp_path / "other.yaml").write_text(tiny_setup["profile"].read_text())
    other = [a if a != "profile.yaml" else str(tmp_path / "other.yaml") for a in relative]
    empty = runner.invoke(main, ["bench", "render", str(tiny_setup["spec"]), "--out", str(tmp_path / "b"), *other])
    assert empty.exit_code == 1 and not (tmp_path / "b").exists()  # no empty report where a finished one may be
    assert "no finished runs of profile" in empty.stderr and f"they have runs of profile '{tiny_setup['profile']}'" in (
        " ".join(empty.stderr.split())
    )


def test_same_config_in_another_spec_is_copied_not_rerun(tiny_setup, mlflow_server, tmp_path):
    runner = CliRunner()
    recorded = runner.invoke(
        main, ["--quiet", "bench", "run", str(tiny_setup["spec"]), *_args(tiny_setup, mlflow_server)]
    )
    assert recorded.exit_code == 0, recorded.output  # the original runs (recorded already when run after the e2e test)
    spec = yaml.safe_load(tiny_setup["spec"].read_text())
    spec["name"] = "tiny_copy"
    path = tmp_path / "tiny_copy.yaml"
    path.write_text(yaml.safe_dump(spec))
    result = runner.invoke(main, ["--quiet", "bench", "run", str(path), *_args(tiny_setup, mlflow_server)])
    assert result.exit_code == 0, result.output
    assert "0 already recorded, 4 copied from other specs, 0 executed" in result.output
    originals = {r.data.tags["config_hash"]: r for r in _seed_runs(mlflow_server, "tiny_hmm", "FINISHED")}
    copies = _seed_runs(mlflow_server, "tiny_copy", "FINISHED")
    assert len(copies) == 4
    client = MlflowClient(mlflow_server)
    for copy in copies:
        original = originals[copy.data.tags["config_hash"]]
        assert copy.data.tags["copied_from"] == original.info.run_id and copy.data.tags["spec"] == "tiny_copy"
        assert copy.data.metrics == original.data.metrics and copy.data.params == original.data.params
        assert client.get_run(copy.data.tags["mlflow.parentRunId"]).info.experiment_id == copy.info.experiment_id
        assert {a.path for a in client.list_artifacts(copy.info.run_id)} >= {"confusion.json", "predictions.csv"}


def test_killed_run_resumes_without_duplicates(tiny_setup, mlflow_server, tmp_path):
    """Kill a reproduction after its first finished run; the rerun completes it with the same results
    as an uninterrupted reproduction."""
    spec = yaml.safe_load(tiny_setup["spec"].read_text())
    spec["name"] = "tiny_resume"
    spec["params"]["n_iter"] = 6  # a config no other test has recorded, so every run really executes
    spec_path = tmp_path / "tiny_resume.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    command = [sys.executable, "-m", "clue_ai", "--quiet", "bench", "run", str(spec_path)]
    command += _args(tiny_setup, mlflow_server)
    process = subprocess.Popen(command, env={**os.environ, "PYTHONPATH": os.getcwd()})
    deadline = time.monotonic() + 240
    while not _seed_runs(mlflow_server, "tiny_resume", "FINISHED"):
        assert process.poll() is None, "the run ended before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished_before = len(_seed_runs(mlflow_server, "tiny_resume", "FINISHED"))
    assert finished_before < 4, "the run finished before it was killed; the test did not interrupt it"

    resumed = CliRunner().invoke(main, ["--quiet", "bench", "run", str(spec_path), *_args(tiny_setup, mlflow_server)])
    assert resumed.exit_code == 0, resumed.output
    assert f"{finished_before} already recorded, 0 copied from other specs, {4 - finished_before} executed" in (
        resumed.output
    )
    runs = _seed_runs(mlflow_server, "tiny_resume")
    assert len(runs) == 4 and all(r.info.status == "FINISHED" for r in runs)

    reference_uri = f"sqlite:///{tmp_path / 'reference.db'}"
    uninterrupted = CliRunner().invoke(
        main, ["--quiet", "bench", "run", str(spec_path), *_args(tiny_setup, reference_uri)]
    )
    assert uninterrupted.exit_code == 0, uninterrupted.output
    reference = {r.data.tags["config_hash"]: r.data.metrics["f1"] for r in _seed_runs(reference_uri, "tiny_resume")}
    assert {r.data.tags["config_hash"]: r.data.metrics["f1"] for r in runs} == reference


def test_clue_ai_through_the_runner_with_gradcam(tiny_setup, mlflow_server, tmp_path):
    """CLUE-AI (AlexNet, random weights) runs, records its provenance and a Grad-CAM map that renders."""
    spec = {
        "name": "tiny_clue",
        "title": "Tiny CLUE-AI with Grad-CAM",
        "dataset": "tiny",
        "seeds": 1,
        "test_size": 0.34,
        "params": {"backbone": "alexnet", "pretrained": "random", "epochs": 2, "hidden": 16, "fusion_hidden": 8},
        "preprocess": {"sample_hz": 1.0, "window_s": 4.0},
        "variants": [{"label": "CLUE-AI", "params": {}}],
        "outputs": [
            {"kind": "table", "name": "tiny_clue", "metrics": ["train_seconds_per_epoch", "test_seconds"]},
            {"kind": "gradcam", "name": "tiny_gradcam", "target_class": "OTA"},
        ],
    }
    path = tmp_path / "tiny_clue.yaml"
    path.write_text(yaml.safe_dump(spec))
    result = CliRunner().invoke(main, ["--quiet", "bench", "run", str(path), *_args(tiny_setup, mlflow_server)])
    assert result.exit_code == 0, result.output
    (run,) = _seed_runs(mlflow_server, "tiny_clue", "FINISHED")
    assert '"weights": "random"' in run.data.tags["weights_provenance"]
    assert run.data.metrics["store_frames_extracted"] > 0 and run.data.metrics["train_seconds_per_epoch"] > 0
    artifacts = {a.path for a in MlflowClient(mlflow_server).list_artifacts(run.info.run_id)}
    assert {"gradcam.npz", "gradcam.json"} <= artifacts
    out = tmp_path / "report"
    rendered = CliRunner().invoke(
        main, ["bench", "render", str(path), "--out", str(out), *_args(tiny_setup, mlflow_server)]
    )
    assert rendered.exit_code == 0, rendered.output
    assert (out / "figures" / "tiny_gradcam.png").stat().st_size > 5000
    assert "random (not ImageNet) weights" in (out / "README.md").read_text()


def test_dask_local_cluster_gives_the_local_results(tiny_setup, mlflow_server, tmp_path):
    """The same runs on a Dask LocalCluster of two worker processes equal the local executor's, run for run:
    both compute with the same recorded thread count (Dask's workers start with OMP_NUM_THREADS=1, this
    process with every core)."""
    spec = yaml.safe_load(tiny_setup["spec"].read_text())
    spec["name"] = "tiny_dask"
    spec["params"]["n_iter"] = 7  # a config no other test records, so both executors really run it
    path = tmp_path / "tiny_dask.yaml"
    path.write_text(yaml.safe_dump(spec))
    dask_args = ["--executor", "dask", "--workers", "2", "--threads", "2"]
    on_dask = CliRunner().invoke(
        main, ["--quiet", "bench", "run", str(path), *_args(tiny_setup, mlflow_server, *dask_args)]
    )
    assert on_dask.exit_code == 0, on_dask.output
    assert "4 executed, 0 failed" in on_dask.output
    local_uri = f"sqlite:///{tmp_path / 'local.db'}"
    local = CliRunner().invoke(
        main, ["--quiet", "bench", "run", str(path), *_args(tiny_setup, local_uri, "--threads", "2")]
    )
    assert local.exit_code == 0, local.output

    def results(uri: str) -> dict[str, dict[str, float]]:
        keys = ("f1", "precision", "recall", "noise_0.50/f1")
        return {r.data.tags["config_hash"]: {k: r.data.metrics[k] for k in keys} for r in _seed_runs(uri, "tiny_dask")}

    assert len(results(mlflow_server)) == 4
    assert results(mlflow_server) == results(local_uri)
    assert {
        r.data.tags["threads"] for r in _seed_runs(mlflow_server, "tiny_dask") + _seed_runs(local_uri, "tiny_dask")
    } == {"2"}


def test_cross_dataset_spec_trains_on_one_dataset_and_tests_on_another(tiny_setup, mlflow_server, tmp_path):
    """Train on the tiny dataset, test on a SAFE-vs-failure relabelling of it through a class map."""
    from clue_ai.data import Dataset

    source = Dataset.open(tiny_setup["data"] / "tiny")
    relabelled = []
    for episode_id in source.ids:
        episode = source.load(episode_id)
        episode.label = "success" if episode.label == "SAFE" else "failure"
        relabelled.append(episode)
    write_dataset(tiny_setup["data"] / "binary", relabelled, classes=["success", "failure"])
    spec = yaml.safe_load(tiny_setup["spec"].read_text())
    spec.update(name="tiny_cross", test_dataset=str(tiny_setup["data"] / "binary"), test_noise=[0.0])
    spec["class_map"] = {"SAFE": "success", "*": "failure"}
    path = tmp_path / "tiny_cross.yaml"
    path.write_text(yaml.safe_dump(spec))
    result = CliRunner().invoke(main, ["--quiet", "bench", "run", str(path), *_args(tiny_setup, mlflow_server)])
    assert result.exit_code == 0, result.output
    runs = _seed_runs(mlflow_server, "tiny_cross", "FINISHED")
    assert len(runs) == 4 and all(r.data.metrics["test_episodes"] == 12 for r in runs)
    assert all(r.data.metrics["train_episodes"] == 12 for r in runs)
    assert all(set(r.data.metrics) >= {"f1_success", "f1_failure"} for r in runs)


def test_scheduler_needs_the_dask_executor(tiny_setup):
    result = CliRunner().invoke(main, ["bench", "run", str(tiny_setup["spec"]), "--scheduler", "tcp://127.0.0.1:1"])
    assert result.exit_code == 1 and "--scheduler needs --executor dask" in result.output


def test_reproduce_runs_suite_specs_and_writes_the_report(tiny_setup, mlflow_server, tmp_path):
    """The main job's path (`clue-ai reproduce`) at a tiny size: suite specs, a small profile, the report."""
    profile = {
        "seeds": 1,
        "params": {
            "clue-ai": {"backbone": "alexnet", "pretrained": "random", "epochs": 1, "hidden": 16, "fusion_hidden": 8},
            "violet-lstm": {"epochs": 2},
            "ipca-hmm": {"audio_weight": 0.0, "n_iter": 3},
        },
        "datasets": {"default": {"path": "tiny"}},
    }
    (tmp_path / "tiny_profile.yaml").write_text(yaml.safe_dump(profile))
    out = tmp_path / "reports"
    args = ["--quiet", "reproduce", "--only", "comparative", "--out", str(out)]
    args += _args(tiny_setup, mlflow_server)
    args[args.index("--profile") + 1] = str(tmp_path / "tiny_profile.yaml")
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "4 runs planned" in result.output and f"report: {out / 'README.md'}" in result.output
    table = (out / "tables" / "comparative.md").read_text()
    for label in ("HMM", "Violet-LSTM", "CLUE-AI w/ RNN", "CLUE-AI w/ LSTM"):
        assert label in table
    assert "94.34 ± 2.26" in table  # the paper's value printed beside ours
    index = (out / "README.md").read_text()
    assert "Comparative performance analysis" in index
    assert f"device cpu ({cpu_description()})." in index  # which machine kind: its numerics shape the tables
    summary = json.loads((out / "report.json").read_text())  # the same identity, for tools (bench compare)
    assert summary["specs"] == {"comparative": {"runs": 4, "expected": 4, "skipped": None}}
    assert summary["devices"] == [f"cpu ({cpu_description()})"] and len(summary["fingerprints"]) == 1
    (dataset,) = summary["datasets"]
    assert Path(dataset["path"]).name == "tiny" and dataset["fingerprint"] == summary["fingerprints"][0]
    assert report_identity(out).device == f"cpu ({cpu_description()})"
    # each variant's price for the next reproduction's progress estimate: its run's seconds, extraction aside
    runs = {r.data.tags["variant"]: r for r in _seed_runs(mlflow_server, "comparative", "FINISHED")}
    prices = reported_costs(out / "report.json", str(tmp_path / "tiny_profile.yaml"))
    assert set(prices) == {("comparative", label) for label in runs}
    for label, run in runs.items():
        recurring = run_seconds(run) - run.data.metrics.get("extract_seconds", 0.0)
        assert prices["comparative", label] == pytest.approx(max(recurring, 0.0), abs=0.01)
    unknown = CliRunner().invoke(main, ["reproduce", "--only", "nope"])
    assert unknown.exit_code == 1 and "unknown spec(s) ['nope']" in unknown.output


def _race(setup, uri: str, spec: Path, profile: Path) -> list[subprocess.CompletedProcess]:
    """Two `bench run` processes started together on one store."""
    command = [sys.executable, "-m", "clue_ai", "--quiet", "bench", "run", str(spec), *_args(setup, uri)]
    command[command.index("--profile") + 1] = str(profile)
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    processes = [subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    outputs = [p.communicate(timeout=500) for p in processes]
    return [
        subprocess.CompletedProcess(command, p.returncode, o.decode(), e.decode())
        for p, (o, e) in zip(processes, outputs, strict=True)
    ]


def _executed(process: subprocess.CompletedProcess) -> int:
    return int(re.search(r"(\d+) executed", process.stdout).group(1))


@pytest.mark.parametrize("store", ["fresh", "existing"])
def test_two_runners_on_one_store_record_every_run_once(tiny_setup, tmp_path, store):
    """Two drivers at once on a new SQLite store (created and migrated once, under its lock), and on a store
    that already holds part of the spec and a killed run's leftover: every config hash ends recorded exactly
    once, both exit 0, neither prints a traceback."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    spec = yaml.safe_load(tiny_setup["spec"].read_text())
    spec.update(name="tiny_race", seeds=3)
    spec["params"]["n_iter"] = 8
    spec_path = tmp_path / "tiny_race.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    profile = tmp_path / "profile3.yaml"
    profile.write_text(yaml.safe_dump({"seeds": 3, "datasets": {"tiny": {"path": "tiny"}}}))
    recorded_before = 0
    if store == "existing":
        one_seed = tmp_path / "profile1.yaml"
        one_seed.write_text(yaml.safe_dump({"seeds": 1, "datasets": {"tiny": {"path": "tiny"}}}))
        args = ["--quiet", "bench", "run", str(spec_path), *_args(tiny_setup, uri)]
        args[args.index("--profile") + 1] = str(one_seed)
        first = CliRunner().invoke(main, args)
        assert first.exit_code == 0, first.output
        recorded_before = 2
        options = BenchOptions(profile=str(profile), data_dir=tiny_setup["data"])
        killed = next(r for r in plan(load_spec(spec_path), options) if r.seed == 2)
        experiment = MlflowClient(uri).get_experiment_by_name("tiny_race")
        MlflowClient(uri).create_run(
            experiment.experiment_id, tags={"role": "seed", "config_hash": killed.config_hash}
        )  # the RUNNING leftover of a killed driver: whoever claims the run deletes it and runs it again

    processes = _race(tiny_setup, uri, spec_path, profile)
    for process in processes:
        assert process.returncode == 0, process.stderr[-3000:]
        assert "Traceback" not in process.stderr, process.stderr[-3000:]
    assert sum(_executed(p) for p in processes) == 6 - recorded_before
    finished = _seed_runs(uri, "tiny_race", "FINISHED")
    hashes = [r.data.tags["config_hash"] for r in finished]
    assert len(hashes) == 6 and len(set(hashes)) == 6
    client = MlflowClient(uri)
    experiment_id = client.get_experiment_by_name("tiny_race").experiment_id
    variants = client.search_runs([experiment_id], filter_string="tags.role = 'variant'")
    assert len(variants) == 2  # one parent per variant, not one per process
    assert {r.data.tags["mlflow.parentRunId"] for r in finished} == {v.info.run_id for v in variants}
    assert len(_seed_runs(uri, "tiny_race")) == 6  # nothing unfinished left
    assert sum("1 unfinished removed" in p.stdout for p in processes) == (store == "existing")
    assert not client.search_registered_models("name LIKE 'clue-ai-claim.%'")  # every claim released


def test_every_spec_is_planned_before_any_run_so_the_progress_total_is_the_whole_reproduction(tiny_setup, tmp_path):
    second = yaml.safe_load(tiny_setup["spec"].read_text())
    second.update(name="tiny_second", variants=second["variants"][:1], outputs=[])
    second_path = tmp_path / "tiny_second.yaml"
    second_path.write_text(yaml.safe_dump(second))
    options = BenchOptions(
        profile=str(tiny_setup["profile"]),
        data_dir=tiny_setup["data"],
        tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}",
        cache_dir=tiny_setup["root"] / "cache",
    )
    events: list[tuple[str, object]] = []
    result = run_specs(
        [load_spec(tiny_setup["spec"]), load_spec(second_path)],
        options,
        on_run_done=lambda o: events.append(("done", o.run.spec_name, o.seconds, o.run.config_hash)),
        on_planned=lambda runs, recorded: events.append(("planned", len(runs))),
    )
    assert result.planned == 6 and not result.failures
    assert events[0] == ("planned", 6) and [e for e in events if e[0] == "planned"] == [("planned", 6)]
    assert [e[1] for e in events[1:]] == ["tiny_hmm"] * 4 + ["tiny_second"] * 2  # still one spec after another
    # the first spec's runs executed here, each timed over at least its MLflow run's span (the inline executor
    # runs it within submit); the second spec copies its one variant's runs: not timed
    client = MlflowClient(options.resolved_tracking_uri)
    experiment = client.get_experiment_by_name("tiny_hmm").experiment_id
    for _, _, seconds, config_hash in events[1:5]:
        (recorded,) = client.search_runs([experiment], f"tags.config_hash = '{config_hash}'")
        assert seconds >= (recorded.info.end_time - recorded.info.start_time) / 1000
    assert [e[2] for e in events[5:]] == [None, None]
    # what a resumed reproduction would start its ETA from: the executed runs' costs, by variant, not the copies
    from benchmark.tracking import RunStore
    from benchmark.work import recorded

    finished = RunStore(options.resolved_tracking_uri).finished_by_hash().values()
    runs = client.search_runs([experiment], "tags.role = 'seed'")
    store = recorded(finished, {r.data.tags["variant_hash"] for r in runs})
    assert store.hashes == {r.data.tags["config_hash"] for r in runs}  # the copies' configs are the same
    costs = store.costs
    assert sorted(len(c) for c in costs.values()) == [2, 2]  # two variants of two seeds; the copies say nothing
    for run in runs:
        seconds = (run.info.end_time - run.info.start_time) / 1000
        assert (seconds, run.data.metrics["extract_seconds"]) in costs[run.data.tags["variant_hash"]]


def test_unknown_profile_fails_before_creating_the_store(tiny_setup, tmp_path):
    db = tmp_path / "never.db"
    result = CliRunner().invoke(
        main, ["bench", "run", str(tiny_setup["spec"]), "--profile", "nosuch", "--tracking-uri", f"sqlite:///{db}"]
    )
    assert result.exit_code == 1 and "unknown profile 'nosuch'" in result.output
    assert not db.exists()


def test_schema_error_does_not_hide_method_errors(tmp_path):
    bad = {
        "name": "typos",
        "titel": "a typo'd field name",
        "method": "ipca-hmm",
        "variants": [{"label": "x", "params": {"n_componets": 2}}, {"label": "y", "method": "nope"}],
    }
    (tmp_path / "typos.yaml").write_text(yaml.safe_dump(bad))
    result = CliRunner().invoke(main, ["bench", "validate", str(tmp_path / "typos.yaml")])
    assert result.exit_code == 1
    assert "titel: Extra inputs are not permitted" in result.output and "title: Field required" in result.output
    assert "variant 'x': ipca-hmm: unknown parameter(s) ['n_componets']" in result.output
    assert "variant 'y': unknown method 'nope'" in result.output
    assert "4 problem(s)" in result.output


def test_new_weights_or_a_changed_episode_make_runs_execute_again(tiny_setup, tmp_path, monkeypatch):
    """Run identity holds the resolved weights and the verified dataset fingerprint, never just `pretrained: auto`."""
    import shutil

    from tests.conftest import fake_checkpoint

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))  # no checkpoint anywhere: random weights
    data = tmp_path / "data"
    shutil.copytree(tiny_setup["data"] / "tiny", data / "tiny")
    spec = {
        "name": "tiny_identity",
        "title": "Identity",
        "dataset": "tiny",
        "seeds": 1,
        "test_size": 0.34,
        "params": {"backbone": "alexnet", "epochs": 1, "hidden": 8, "fusion_hidden": 8, "modalities": ["frames"]},
        "preprocess": {"sample_hz": 1.0},
        "variants": [{"label": "CLUE-AI", "params": {}}],
    }
    path = tmp_path / "identity.yaml"
    path.write_text(yaml.safe_dump(spec))
    uri = f"sqlite:///{tmp_path / 'identity.db'}"
    args = ["--quiet", "bench", "run", str(path), *_args({**tiny_setup, "data": data}, uri)]

    def run(*extra: str) -> str:
        result = CliRunner().invoke(main, [*args, *extra])
        assert result.exit_code == 0, result.output
        return result.output

    assert "1 executed" in run() and "1 already recorded, 0 copied from other specs, 0 executed" in run()
    weights = tmp_path / "weights"
    fake_checkpoint(weights, "alexnet", monkeypatch)  # lookup only: a generated state dict, never ImageNet
    assert "0 already recorded, 0 copied from other specs, 1 executed" in run("--weights-dir", str(weights))
    assert "1 already recorded" in run("--weights-dir", str(weights))
    episode = next((data / "tiny").glob("ota-*"))
    (episode / "frames" / "000000.png").write_bytes((episode / "frames" / "000001.png").read_bytes())
    refused = CliRunner().invoke(main, [*args, "--weights-dir", str(weights)])
    assert refused.exit_code == 1 and "dataset changed since it was finalised" in refused.output
    assert CliRunner().invoke(main, ["dataset", "finalise", str(data / "tiny")]).exit_code == 0
    assert "0 already recorded, 0 copied from other specs, 1 executed" in run("--weights-dir", str(weights))
