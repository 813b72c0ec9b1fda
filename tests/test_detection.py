"""Failure detection: the spec's task and normal class, binary training, the detection metrics and their statistics,
and a tiny detection spec end to end (runs, copies, MLflow metrics, the rendered table)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from sklearn.metrics import balanced_accuracy_score, f1_score, roc_auc_score

from benchmark.plan import expand
from benchmark.records import detection_metrics
from benchmark.render.stats import DETECTION, Predictions, constant_failure, interval, paired_test, table_stats
from benchmark.render.tables import Table, TableRow, to_csv, to_markdown
from benchmark.spec import DETECTION_METRICS, load_profile, load_spec, spec_problems
from benchmark.tracking import RunStore
from clue_ai.cli import main
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError
from clue_ai.metrics import MeanStd, detection_scores
from clue_ai.pipeline import FAILURE, Pipeline, binary_labels
from tests.conftest import make_episode, write_dataset
from tests.test_check_method import _Pixels
from tests.test_runner import _args, _seed_runs, tiny_setup  # noqa: F401 (tiny_setup: the module's fixture)

CLASSES = ["SAFE", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA"]
SPEC = {
    "name": "det",
    "title": "Detection",
    "method": "ipca-hmm",
    "task": "detection",
    "variants": [{"label": "HMM"}, {"label": "HMM (binary)", "train_labels": "binary"}],
    "outputs": [{"kind": "table", "name": "det"}],
}


def _problems(tmp_path: Path, **changes) -> list[str]:
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump({**SPEC, **changes}))
    return spec_problems(path)[1]


def test_a_detection_spec_is_validated_with_clear_errors(tmp_path):
    assert _problems(tmp_path) == []
    assert load_spec_from(tmp_path, SPEC).outputs[0].metrics == list(DETECTION_METRICS)  # the default
    (bad_task,) = _problems(tmp_path, task="segmentation")
    assert "spec.yaml: task: Input should be 'identification' or 'detection'" in bad_task
    (mixed,) = _problems(tmp_path, outputs=[{"kind": "table", "name": "t", "metrics": ["f1", "auroc"]}])
    assert "metrics ['f1'] are identification's; a task: detection table chooses from" in mixed
    (ident,) = _problems(tmp_path, task="identification", variants=[{"label": "HMM"}], outputs=[
        {"kind": "table", "name": "t", "metrics": ["auroc"]}])  # fmt: skip
    assert "output 't': metrics ['auroc'] need task: detection" in ident
    (binary,) = _problems(tmp_path, task="identification", outputs=[])
    assert "variants ['HMM (binary)'] train on binary labels: only a spec with task: detection can" in binary
    (figure,) = _problems(tmp_path, outputs=[{"kind": "confusion", "name": "c"}])
    assert "a task: detection spec renders kind: table only" in figure
    (failure,) = _problems(tmp_path, normal_class="failure")
    assert "normal_class 'failure' is the name binary training gives every other class" in failure
    (unknown,) = _problems(tmp_path, outputs=[{"kind": "table", "name": "t", "metrics": ["aucroc"]}])
    assert "unknown metrics ['aucroc']" in unknown


def load_spec_from(tmp_path: Path, spec: dict):
    path = tmp_path / f"{spec['name']}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return load_spec(path)


def _expand(tmp_path, spec: dict, classes=CLASSES, scoring=None, test=None) -> list:
    return expand(
        load_spec_from(tmp_path, spec), "p", load_profile("quick"), Path("/d"), "sha256:0", classes, test,
        scoring_classes=scoring,
    )  # fmt: skip


def test_the_normal_class_is_checked_at_plan_time_against_the_scoring_classes(tmp_path):
    with pytest.raises(ConfigError, match=r"spec file .*det\.yaml: normal_class: 'OK' is not one of the classes the"):
        _expand(tmp_path, {**SPEC, "normal_class": "OK"})
    cross = {**SPEC, "test_dataset": "real", "class_map": {"SAFE": "success", "*": "failure"}}
    with pytest.raises(ConfigError, match=r"normal_class: 'SAFE' is not .* \(the test_dataset's \['success', 'fail"):
        _expand(tmp_path, cross, scoring=["success", "failure"], test=(Path("/r"), "sha256:1"))
    runs = _expand(
        tmp_path, {**cross, "normal_class": "success"}, scoring=["success", "failure"], test=(Path("/r"), "1")
    )
    assert {r.binary_normal for r in runs} == {None, "success"}
    many = {**cross, "normal_class": "success", "class_map": {"SAFE": "success", "LOC": "success", "*": "failure"}}
    with pytest.raises(ConfigError, match=r"needs one training class that means 'success'.* \['SAFE', 'LOC'\]"):
        _expand(tmp_path, many, scoring=["success", "failure"], test=(Path("/r"), "1"))


def test_binary_training_is_part_of_the_identity_and_leaves_the_class_runs_alone(tmp_path):
    runs = _expand(tmp_path, SPEC)
    classes = {r.seed: r for r in runs if r.variant == "HMM"}
    binary = {r.seed: r for r in runs if r.variant == "HMM (binary)"}
    assert all(r.binary_normal is None for r in classes.values()) and {r.binary_normal for r in binary.values()} == {
        "SAFE"
    }
    for seed, run in binary.items():
        assert run.config_hash != classes[seed].config_hash and run.variant_hash != classes[seed].variant_hash
        assert run.model_copy(update={"binary_normal": None}).config_hash == classes[seed].config_hash
    identification = {**SPEC, "task": "identification", "variants": SPEC["variants"][:1], "outputs": []}
    assert [r.config_hash for r in _expand(tmp_path, identification)] == [r.config_hash for r in classes.values()]


def test_the_detection_spec_reuses_the_comparative_runs_under_the_quick_profile():
    """Its 7-class CLUE-AI, IPCA-HMM and Violet-LSTM rows are the comparative spec's runs: copied, not retrained."""

    def hashes(name: str) -> dict[str, list[str]]:
        runs = expand(
            load_spec(name), "quick", load_profile("quick"), Path("/data/sim-quick"), "sha256:0", CLASSES,
            weights_of=lambda method: {"backbone": "efficientnet_lite0"} if method.name == "clue-ai" else {},
        )  # fmt: skip
        out: dict[str, list[str]] = {}
        for run in runs:
            out.setdefault(run.variant, []).append(run.config_hash)
        return out

    detection, comparative = hashes("detection"), hashes("comparative")
    assert detection["CLUE-AI (7 classes)"] == comparative["CLUE-AI w/ LSTM"]
    assert detection["IPCA-HMM"] == comparative["HMM"] and detection["Violet-LSTM"] == comparative["Violet-LSTM"]
    assert not set(detection["CLUE-AI (binary)"]) & {h for v in comparative.values() for h in v}
    assert len(detection["CLUE-AI (binary)"]) == 3


class _Seen(_Pixels):
    """The frame-colour method, remembering the labels it was trained on."""

    def _fit(self, train, ctx) -> None:
        self.labels_ = {e.id: e.label for e in train}
        super()._fit(train, ctx)


def test_binary_labels_relabel_train_and_test_once_at_the_pipeline(tmp_path):
    episodes = [make_episode(f"{c.lower()}-{k}", c, seed=k, n_frames=2, size=(8, 8)) for c in CLASSES for k in range(2)]
    relabelled = binary_labels(episodes, "SAFE")
    assert [e.label for e in relabelled] == ["SAFE"] * 2 + [FAILURE] * 12
    assert relabelled[5].frames is episodes[5].frames and episodes[5].label == "DIS"  # data shared, originals kept
    dataset = Dataset.open(write_dataset(tmp_path / "ds", episodes, classes=CLASSES))
    method = _Seen(_Seen.Params())
    result = Pipeline(dataset, None, "cpu").run(method, 0, 0.5, binary_normal="SAFE")
    assert method.classes_ == ["SAFE", FAILURE] and set(method.labels_.values()) == {"SAFE", FAILURE}
    (clean,) = result.evaluations
    assert clean.classes == ["SAFE", FAILURE] and set(clean.truth) == {"SAFE", FAILURE}
    assert clean.truth.count("SAFE") == 1 and len(clean.truth) == 7  # the 7-class split, stratified as before
    assert result.test_ids == Pipeline(dataset, None, "cpu").split(0, 0.5)[1]


def test_detection_metrics_of_hand_made_predictions_are_scikit_learns():
    csv = (
        b"noise_p,episode,label,predicted,p_SAFE,p_LOC,p_OTA\n"
        b"0.0,a,SAFE,SAFE,0.7,0.2,0.1\n"  # score 0.3: normal
        b"0.0,b,SAFE,SAFE,0.4,0.3,0.3\n"  # argmax SAFE, but score 0.6: decided a failure
        b"0.0,c,LOC,LOC,0.1,0.8,0.1\n"
        b"0.0,d,OTA,SAFE,0.6,0.1,0.3\n"  # a missed failure
        b"0.0,e,OTA,OTA,0.2,0.2,0.6\n"
        b"0.5,a,SAFE,LOC,0.3,0.6,0.1\n"
    )
    metrics = detection_metrics(csv, "SAFE")
    truth, score = np.array([0, 0, 1, 1, 1]), np.array([0.3, 0.6, 0.9, 0.4, 0.8])
    decided = score >= 0.5
    assert metrics["detection_failure_f1"] == pytest.approx(f1_score(truth, decided)) == pytest.approx(2 / 3)
    assert metrics["detection_balanced_accuracy"] == pytest.approx(balanced_accuracy_score(truth, decided))
    assert metrics["detection_auroc"] == pytest.approx(roc_auc_score(truth, score)) == pytest.approx(5 / 6)
    assert metrics["noise_0.00/detection_auroc"] == metrics["detection_auroc"]
    assert metrics["noise_0.50/detection_failure_f1"] == 0.0 and np.isnan(metrics["noise_0.50/detection_auroc"])
    binary = (
        b"noise_p,episode,label,predicted,p_SAFE,p_failure\n0.0,a,SAFE,SAFE,0.8,0.2\n0.0,b,failure,failure,0.3,0.7\n"
    )
    assert detection_metrics(binary, "SAFE")["detection_auroc"] == 1.0


def test_the_vectorised_detection_statistics_equal_scikit_learns_one_resample_and_many():
    rng = np.random.default_rng(0)
    for _ in range(40):
        truth = rng.integers(0, 2, rng.integers(4, 80))
        if len(set(truth)) < 2:
            continue
        score = np.round(rng.random(len(truth)), 1)  # ties, and scores exactly at the threshold
        expected = detection_scores(truth, score)
        assert {m: DETECTION[m](truth, score) for m in DETECTION} == pytest.approx(expected, abs=1e-12)
        assert expected["auroc"] == pytest.approx(roc_auc_score(truth, score))
        batch = np.stack([score, score[::-1]])
        assert DETECTION["auroc"].function(truth, batch) == pytest.approx(
            [roc_auc_score(truth, score), roc_auc_score(truth, score[::-1])]
        )
    assert set(DETECTION) == set(DETECTION_METRICS)
    assert np.isnan(DETECTION["auroc"](np.ones(4, dtype=int), rng.random(4)))


def _detection_rows(skill: float, seed: int, n: int = 105) -> Predictions:
    truth = (np.random.default_rng(0).random(n) < 6 / 7).astype(np.int64)
    noise = np.random.default_rng(seed).random(n)
    score = np.clip(skill * truth + (1 - skill) * noise, 0, 1)
    return Predictions(tuple((k // 35, f"e{k % 35}") for k in range(n)), truth, score, 2)


def test_detection_statistics_resolve_a_clear_difference_and_not_identical_rows():
    good, bad = _detection_rows(0.8, seed=1), _detection_rows(0.0, seed=2)
    same = Predictions(good.keys, good.truth, good.predicted.copy(), 2)
    for metric, statistic in DETECTION.items():
        value, low, high = interval(good, statistic)
        assert low <= value <= high and high - low < 0.5, metric
        identical = paired_test(same, good, statistic)
        assert identical.p == 1.0 and identical.delta == 0.0
        rows = table_stats({"good": good, "same": same, "bad": bad}, "good", statistic)
        assert rows["good"].verdict == "reference" and rows["same"].verdict == "not resolved"
        assert np.isnan(rows["same"].mde)
        assert rows["bad"].verdict == "worse" and rows["bad"].p_holm >= rows["bad"].p and rows["bad"].mde > 0
    assert table_stats({"good": good, "bad": bad}, "good", DETECTION["auroc"])["bad"].delta < -0.3
    few = Predictions(
        tuple((0, f"e{k}") for k in range(8)), np.array([0, 0, 1, 1, 1, 1, 1, 1]), np.linspace(0, 1, 8), 2
    )
    assert interval(few, DETECTION["auroc"]) == (1.0, 1.0, 1.0)  # resamples without a normal episode left out
    assert constant_failure(good.truth)["failure_f1"] == pytest.approx(f1_score(good.truth, np.ones_like(good.truth)))


def test_a_detection_table_prints_each_metric_with_its_ci_and_the_headline_comparison():
    good, bad = _detection_rows(0.8, seed=1), _detection_rows(0.0, seed=2)
    statistics = {m: table_stats({"good": good, "bad": bad}, "good", DETECTION[m]) for m in DETECTION_METRICS}
    rows = []
    for label in ("good", "bad"):
        by_metric = {m: statistics[m][label] for m in DETECTION_METRICS}
        ours = {m: MeanStd(0.5, 0.1, 3) for m in DETECTION_METRICS}
        rows.append(TableRow(label, ours, {}, 3, 3, by_metric["auroc"], by_metric, trained_on="7 classes"))
    table = Table("d", "D", list(DETECTION_METRICS), rows, normal_class="SAFE", failure_share=0.857)
    markdown = to_markdown(table)
    assert (
        "|  | trained on | Failure F1 | Balanced accuracy | AUROC | seeds | n | Δ AUROC vs ref. | p (Holm) |"
        in markdown
    )
    auroc = statistics["auroc"]["bad"]
    assert f"50.00 ± 10.00 [{100 * auroc.ci_low:.1f}, {100 * auroc.ci_high:.1f}]" in markdown
    assert "| Failure F1: worse; Balanced accuracy: worse |" in markdown
    header, reference, tested = to_csv(table).splitlines()
    assert header.startswith("variant,trained_on,seeds,n,failure_f1_mean,failure_f1_std,failure_f1_pooled")
    assert header.endswith(
        ",delta_auroc_vs_reference,p_value_auroc,p_holm_auroc,mde_auroc,verdict_auroc,se_episodes_auroc"
    )
    assert reference.startswith("good,7 classes,3,105,50.0000,10.0000,") and reference.endswith(",reference,")
    assert tested.endswith(f",{100 * auroc.mde:.4f},worse,{100 * auroc.se_episodes:.4f}")


def test_a_tiny_detection_spec_end_to_end(tiny_setup, tmp_path):  # noqa: F811
    """An identification spec records a row; the detection spec copies it (now with detection metrics), trains
    the binary row, and renders a detection table from the runs' predictions."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    base = {
        "dataset": "tiny", "seeds": 2, "test_size": 0.5, "method": "ipca-hmm",
        "params": {"audio_weight": 0.0, "n_iter": 5, "n_components": 2}, "preprocess": {"sample_hz": 1.0},
        "test_noise": [0.0, 0.5],
    }  # fmt: skip
    ident = {**base, "name": "tiny_ident", "title": "I", "variants": [{"label": "HMM"}], "outputs": []}
    detect = {
        **base, "name": "tiny_detect", "title": "Tiny detection", "task": "detection", "reference": "HMM (3 classes)",
        "variants": [{"label": "HMM (3 classes)"}, {"label": "HMM (binary)", "train_labels": "binary"}],
        "outputs": [{"kind": "table", "name": "tiny_detect"}],
    }  # fmt: skip
    for spec in (ident, detect):
        (tmp_path / f"{spec['name']}.yaml").write_text(yaml.safe_dump(spec))
    runner = CliRunner()
    first = runner.invoke(main, ["--quiet", "bench", "run", str(tmp_path / "tiny_ident.yaml"), *_args(tiny_setup, uri)])
    assert first.exit_code == 0, first.output
    result = runner.invoke(
        main, ["--quiet", "bench", "run", str(tmp_path / "tiny_detect.yaml"), *_args(tiny_setup, uri)]
    )
    assert result.exit_code == 0, result.output
    assert "4 runs planned, 0 already recorded, 2 copied from other specs, 2 executed, 0 failed" in result.output
    store = RunStore(uri)
    runs = _seed_runs(uri, "tiny_detect", "FINISHED")
    assert len(runs) == 4
    for run in runs:
        keys = {"detection_failure_f1", "detection_balanced_accuracy", "detection_auroc", "noise_0.50/detection_auroc"}
        assert keys <= set(run.data.metrics), run.data.tags["variant"]
        predictions = store.read_artifact(run.info.run_id, "predictions.csv")
        expected = detection_metrics(predictions, "SAFE")  # what the renderer computes from the same file
        assert {k: run.data.metrics[k] for k in expected} == pytest.approx(expected, nan_ok=True)
        header = predictions.decode().splitlines()[0]
        binary = run.data.tags["variant"] == "HMM (binary)"
        assert header.endswith("p_SAFE,p_failure" if binary else "p_SAFE,p_LOC,p_OTA")
        assert ("copied_from" in run.data.tags) != binary
    assert not any(k.startswith("detection_") for r in _seed_runs(uri, "tiny_ident") for k in r.data.metrics)

    out = tmp_path / "report"
    rendered = runner.invoke(
        main, ["bench", "render", str(tmp_path / "tiny_detect.yaml"), "--out", str(out), *_args(tiny_setup, uri)]
    )
    assert rendered.exit_code == 0, rendered.output
    markdown = (out / "tables" / "tiny_detect.md").read_text()
    assert "| AUROC |" in markdown and "| Δ AUROC vs ref. |" in markdown
    assert "| HMM (3 classes) | 3 classes |" in markdown and "| HMM (binary) | binary |" in markdown
    assert "| reference |" in markdown and " [" in markdown and "nan" not in markdown  # every cell has its CI
    lines = (out / "tables" / "tiny_detect.csv").read_text().splitlines()
    assert "auroc_ci_low" in lines[0] and lines[1].startswith("HMM (3 classes),3 classes,2,12,")
    assert (out / "tables" / "tiny_detect.tex").exists()
    index = (out / "README.md").read_text()
    assert "summed probability of every class but SAFE" in index and 'constant "failure" predictor scores' in index
    assert "Failures are 66.7 % of the test episodes" in index  # 8 of the 12 pooled test episodes
