"""Seeds fitted together: the pipeline's and the benchmark's results equal fitting each seed alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from mlflow.tracking import MlflowClient

import clue_ai.cluenet.method as clue_method
from benchmark.runner import run_specs
from benchmark.settings import BenchOptions
from benchmark.spec import load_spec
from clue_ai.cluenet import ClueAI
from clue_ai.data import Dataset
from clue_ai.features import FeatureStore
from clue_ai.methods import Method
from clue_ai.pipeline import Pipeline
from clue_ai.preprocess import PreprocessConfig
from tests.conftest import make_episode, write_dataset

CLASSES = ["SAFE", "LOC", "DIS"]
PRE = {"sample_hz": 1.0, "max_frames": 3, "window_s": 2.0}
PARAMS = {
    "backbone": "resnet18",
    "pretrained": "random",
    "epochs": 4,
    "lr": 1e-3,
    "batch_size": 4,
    "hidden": 16,
    "fusion_hidden": 16,
    "frame_reference": "first",
    "stream_dropout": 0.3,
}
SEEDS = [0, 1, 2]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("together")
    episodes = [
        make_episode(f"{label.lower()}-{k}", label, seed=100 * i + k, n_frames=4)
        for i, label in enumerate(CLASSES)
        for k in range(5)
    ]
    write_dataset(root / "data" / "tiny", episodes, classes=CLASSES)
    return root


@pytest.fixture
def stacked_calls(monkeypatch) -> list[int]:
    """How many models each stacked training took (proves the stacked path ran)."""
    calls: list[int] = []
    original = clue_method.train_stacked

    def counting(nets, *args, **kwargs):
        calls.append(len(nets))
        return original(nets, *args, **kwargs)

    monkeypatch.setattr(clue_method, "train_stacked", counting)
    return calls


def _pipeline(root: Path) -> Pipeline:
    store = FeatureStore(root / "cache")
    return Pipeline(Dataset.open(root / "data" / "tiny"), store, "cpu", PreprocessConfig(**PRE))


def test_run_together_equals_each_run_alone(dataset_root, stacked_calls):
    pipeline = _pipeline(dataset_root)
    alone = [pipeline.run(ClueAI(PARAMS), seed, 0.4, (0.0, 0.5)) for seed in SEEDS]
    assert stacked_calls == []  # a run alone is a plain fit (clue_ai.cluenet.training.train)
    together = pipeline.run_together([ClueAI(PARAMS) for _ in SEEDS], SEEDS, 0.4, (0.0, 0.5))
    assert stacked_calls == [len(SEEDS)]
    for one, many in zip(alone, together, strict=True):
        assert one.test_ids == many.test_ids and one.train_ids == many.train_ids
        for a, b in zip(one.evaluations, many.evaluations, strict=True):
            assert a.noise_p == b.noise_p
            assert a.predicted == b.predicted  # decision for decision
            np.testing.assert_allclose(a.proba, b.proba, atol=1e-4)
        losses = [h["loss"] for h in one.method.history], [h["loss"] for h in many.method.history]
        np.testing.assert_allclose(*losses, rtol=1e-4)
    # the seeds differ: a test that compared a seed with itself could not fail
    assert not np.allclose(together[0].evaluations[0].proba[:2], together[1].evaluations[0].proba[:2])


def test_fit_together_falls_back_to_one_by_one_with_a_hold_out(dataset_root, stacked_calls):
    pipeline = _pipeline(dataset_root)
    params = {**PARAMS, "validation_fraction": 0.3, "epochs": 2}
    alone = pipeline.run(ClueAI(params), 1, 0.4)
    stacked_calls.clear()
    together = pipeline.run_together([ClueAI(params), ClueAI(params)], [1, 2], 0.4)
    assert stacked_calls == []
    np.testing.assert_array_equal(alone.evaluations[0].proba, together[0].evaluations[0].proba)


def test_models_that_cannot_stack_train_one_by_one_from_inputs_read_once(dataset_root, stacked_calls, monkeypatch):
    pipeline = _pipeline(dataset_root)
    params = [PARAMS, {**PARAMS, "batch_size": 3}]  # different batch sizes: can_stack refuses
    alone = [pipeline.run(ClueAI(p), seed, 0.4) for p, seed in zip(params, [1, 2], strict=True)]
    prepared: list[int] = []
    original = ClueAI._training_inputs

    def counting(self, train, ctx):
        prepared.append(ctx.seed)
        return original(self, train, ctx)

    monkeypatch.setattr(ClueAI, "_training_inputs", counting)
    together = pipeline.run_together([ClueAI(p) for p in params], [1, 2], 0.4)
    assert stacked_calls == [] and prepared == [1, 2]  # not stacked, and each model's inputs built once
    for one, many in zip(alone, together, strict=True):
        np.testing.assert_array_equal(one.evaluations[0].proba, many.evaluations[0].proba)
        assert [h["loss"] for h in one.method.history] == [h["loss"] for h in many.method.history]


def test_fit_together_refuses_mixed_methods(dataset_root):
    class Other(ClueAI):
        name = "other-clue-ai"

    with pytest.raises(Exception, match="fit_together takes one"):
        ClueAI.fit_together([ClueAI(PARAMS), Other(PARAMS)], [[], []], [None, None])
    assert ClueAI.trains_together() and not Method.trains_together()


def _bench(root: Path, together: int, uri: str) -> dict[int, dict[str, float]]:
    profile = {"seeds": 3, "fit_together": together, "datasets": {"tiny": {"path": "tiny"}}}
    (root / f"profile{together}.yaml").write_text(yaml.safe_dump(profile))
    spec = {
        "name": f"tiny_clue_{together}",
        "title": "Tiny CLUE-AI",
        "dataset": "tiny",
        "seeds": 3,
        "test_size": 0.4,
        "method": "clue-ai",
        "params": PARAMS,
        "preprocess": PRE,
        "variants": [{"label": "all streams"}],
        "outputs": [{"kind": "table", "name": f"tiny_clue_{together}", "metrics": ["f1"]}],
    }
    path = root / f"tiny_clue_{together}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    options = BenchOptions(
        profile=str(root / f"profile{together}.yaml"),
        tracking_uri=uri,
        data_dir=root / "data",
        cache_dir=root / "cache",
    )
    result = run_specs([load_spec(path)], options)
    assert result.failures == [] and result.executed == 3
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name(f"tiny_clue_{together}")
    runs = client.search_runs([experiment.experiment_id], "tags.role = 'seed'")
    assert {r.data.tags["fitted_together"] for r in runs} == {str(together)}
    return {int(r.data.tags["seed"]): r.data.metrics for r in runs}


def test_benchmark_records_every_seed_of_a_batch_as_its_own_run(dataset_root, stacked_calls, tmp_path):
    # two stores: in one, the second spec would copy the first one's runs (the same config hashes)
    alone = _bench(dataset_root, 1, f"sqlite:///{tmp_path / 'alone.db'}")
    stacked_calls.clear()
    together = _bench(dataset_root, 3, f"sqlite:///{tmp_path / 'together.db'}")
    assert stacked_calls == [3]
    assert sorted(alone) == sorted(together) == [0, 1, 2]
    for seed in alone:
        for metric in ("f1", "precision", "recall", "accuracy"):
            assert alone[seed][metric] == pytest.approx(together[seed][metric], abs=1e-9), (seed, metric)
