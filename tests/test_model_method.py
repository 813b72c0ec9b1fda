"""The ``clue-ai`` method: fitting, determinism, caching, reporting, persistence, Grad-CAM, errors."""

from __future__ import annotations

import numpy as np
import optuna
import pytest
import torchvision

from clue_ai.cluenet import ClueAI
from clue_ai.errors import ConfigError, DataError, NotFittedError
from clue_ai.features import FeatureStore
from clue_ai.methods import Explanation, Method, MethodContext, get_method
from clue_ai.preprocess import PixelDropout, PreprocessConfig, with_pixel_dropout
from tests.conftest import fake_checkpoint, make_episode

CLASSES = ["SAFE", "LOC", "DIS"]
PRE = PreprocessConfig(sample_hz=1.0, max_frames=3, window_s=2.0)
FAST = {"backbone": "resnet18", "pretrained": "random", "epochs": 25, "lr": 1e-3, "batch_size": 4}


def _episodes(n_per_class: int = 2, offset: int = 0):
    episodes = [
        make_episode(f"{label.lower()}-{k}", label, seed=100 * i + k + offset, n_frames=4)
        for i, label in enumerate(CLASSES)
        for k in range(n_per_class)
    ]
    for episode in episodes:
        episode.dataset_fingerprint = "sha256:tiny"  # as if loaded from a dataset: features are cached by id
    return episodes


def _ctx(store: FeatureStore, **kw) -> MethodContext:
    return MethodContext(classes=CLASSES, features=store, preprocess=PRE, **kw)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return FeatureStore(tmp_path_factory.mktemp("features"))


@pytest.fixture(scope="module")
def fitted(store):
    method = ClueAI(FAST)
    episodes = _episodes()
    method.fit(episodes, _ctx(store))
    return method, episodes


def test_registered_under_its_name():
    assert get_method("clue-ai") is ClueAI
    assert ClueAI().params.backbone == "vgg16" and ClueAI().params.epochs == 40 and ClueAI().params.lr == 1e-4


def test_overfits_a_tiny_dataset(fitted, store):
    method, episodes = fitted
    assert method.predict(episodes, _ctx(store)) == [e.label for e in episodes]
    proba = method.predict_proba(episodes, _ctx(store))
    assert proba.shape == (6, 3)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    assert method.history[-1]["train_f1"] == 1.0


def test_same_seed_same_probabilities_and_a_second_run_extracts_nothing(fitted, store):
    _, episodes = fitted  # the fixture's fit extracted these episodes' features
    store.reset_stats()
    one, two, other = ClueAI({**FAST, "epochs": 3}), ClueAI({**FAST, "epochs": 3}), ClueAI({**FAST, "epochs": 3})
    one.fit(episodes, _ctx(store))
    assert store.stats.forward_passes == 0 and store.stats.frames_extracted == 0 and store.stats.cache_hits == 18
    two.fit(episodes, _ctx(store))
    other.fit(episodes, _ctx(store, seed=1))
    proba = one.predict_proba(episodes, _ctx(store))
    np.testing.assert_array_equal(two.predict_proba(episodes, _ctx(store)), proba)
    assert not np.array_equal(other.predict_proba(episodes, _ctx(store)), proba)


def test_report_each_epoch_and_let_its_exception_through(store):
    class Pruned(Exception):
        pass

    seen = []

    def report(epoch, value):
        seen.append((epoch, value))
        if epoch == 2:
            raise Pruned

    with pytest.raises(Pruned):
        ClueAI({**FAST, "epochs": 10}).fit(_episodes(), _ctx(store, report=report))
    assert [e for e, _ in seen] == [0, 1, 2] and all(0 <= v <= 1 for _, v in seen)


def test_validation_episodes_drive_the_reported_value(store):
    values = []
    method = ClueAI({**FAST, "epochs": 3})
    method.fit(_episodes(), _ctx(store, report=lambda e, v: values.append(v), validation=_episodes(1, offset=50)))
    assert [h["val_f1"] for h in method.history] == values
    held = ClueAI({**FAST, "epochs": 2, "validation_fraction": 0.5})
    held.fit(_episodes(), _ctx(store))
    assert "val_f1" in held.history[0]


def test_explain_gives_attention_per_sampled_frame(fitted, store):
    method, episodes = fitted
    result = method.explain(episodes[0], _ctx(store))
    assert result.target == "SAFE" and set(result.probabilities) == set(CLASSES)
    assert result.frame_indices == [0, 2, 3] and len(result.frame_weights) == 3
    assert sum(result.frame_weights) == pytest.approx(1.0)
    assert result.frame_index == result.frame_indices[int(np.argmax(result.frame_weights))]
    assert method.provenance == {
        "backbone": "resnet18",
        "pooling": "avg",
        "weights": "random",
        "init_seed": 0,
        "torchvision": torchvision.__version__.split("+")[0],
        "precision": store.precision(method.params.backbone_spec()),  # auto, resolved on this CPU
        "trunk": "eager",  # auto without a C++ compiler (the tests' CXX names none)
    }


def test_test_time_noise_uses_and_caches_noisy_features(fitted, store):
    method, episodes = fitted
    noisy_episodes = [with_pixel_dropout(e, PixelDropout(0.6, 3)) for e in episodes]
    store.reset_stats()
    noisy = method.predict_proba(noisy_episodes, _ctx(store))
    assert store.stats.frames_extracted == 18
    store.reset_stats()
    np.testing.assert_array_equal(method.predict_proba(noisy_episodes, _ctx(store)), noisy)
    assert store.stats.frames_extracted == 0
    assert not np.array_equal(noisy, method.predict_proba(episodes, _ctx(store)))
    with pytest.raises(DataError, match="training episodes must be clean"):
        ClueAI(FAST).fit(noisy_episodes, _ctx(store))


def test_gradcam_through_the_whole_model(fitted, store, tmp_path):
    method, episodes = fitted
    ctx = _ctx(store)
    result = method.explain(episodes[0], ctx, frame=2)
    assert isinstance(result, Explanation)
    assert result.heatmap.shape == (224, 224) and result.overlay().shape == (224, 224, 3)
    assert result.heatmap.std() > 0 and result.heatmap.min() >= 0 and result.heatmap.max() <= 1
    assert result.frame_index == 2 and result.target == "SAFE"
    other = method.explain(episodes[0], ctx, frame=2, target="DIS")
    assert not np.allclose(other.heatmap, result.heatmap)
    assert all(p.grad is None for p in method.network.parameters())
    with pytest.raises(ConfigError, match=r"frame 1 is not one the model sees.*\[0, 2, 3\]"):
        method.explain(episodes[0], ctx, frame=1)
    with pytest.raises(ConfigError, match="unknown class"):
        method.explain(episodes[0], ctx, target="FCA")


def test_save_and_load_round_trip(fitted, store, tmp_path):
    method, episodes = fitted
    method.save(tmp_path / "model", extra={"training": {"seed": 0}})
    loaded, config = Method.load(tmp_path / "model")
    assert isinstance(loaded, ClueAI) and config["method"] == "clue-ai"
    assert (
        config["classes"] == CLASSES and config["provenance"] == method.provenance and config["training"]["seed"] == 0
    )
    assert loaded.preprocess_ == PRE
    np.testing.assert_array_equal(
        loaded.predict_proba(episodes, _ctx(store)), method.predict_proba(episodes, _ctx(store))
    )
    other_classes = MethodContext(classes=["SAFE", "LOC"], features=store, preprocess=PreprocessConfig())
    np.testing.assert_array_equal(  # inference: the model's classes and preprocessing, whatever the context says
        loaded.predict_proba(episodes, other_classes), method.predict_proba(episodes, _ctx(store))
    )
    deaf = make_episode("deaf", "SAFE", n_frames=4)
    deaf.audio = None
    with pytest.raises(DataError, match=r"deaf.*audio.*clue-ai uses"):
        loaded.predict_proba([deaf], _ctx(store))
    with pytest.raises(ConfigError, match="not a saved model folder"):
        ClueAI.load(tmp_path)
    with pytest.raises(NotFittedError):
        ClueAI(FAST).predict_proba(episodes, _ctx(store))


def test_refuses_other_backbone_weights_than_it_was_trained_on(store, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))
    method = ClueAI({**FAST, "pretrained": "auto", "epochs": 1})
    method.fit(_episodes(1), _ctx(store))  # no checkpoint: random weights (with a warning)
    weights_dir = tmp_path / "weights"
    fake_checkpoint(weights_dir, "resnet18", monkeypatch)  # lookup only: random weights under a checkpoint name
    with pytest.raises(ConfigError, match="trained on backbone weights"):
        method.predict_proba(_episodes(1), _ctx(FeatureStore(store.root, weights_dir=weights_dir)))


@pytest.mark.parametrize("modalities", [["frames"], ["audio", "proprio"]])
def test_modality_subsets(store, modalities):
    method = ClueAI({**FAST, "epochs": 2, "modalities": modalities})
    method.fit(_episodes(1), _ctx(store))
    assert method.predict_proba(_episodes(1), _ctx(store)).shape == (3, 3)
    assert method.modalities == tuple(modalities)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"backbone": "vgg19"}, r"backbone.*'vgg16'"),
        ({"modalities": []}, "at least one modality"),
        ({"modalities": ["frames", "depth"]}, r"unknown modalities \['depth'\]"),
        ({"recurrent": "gru"}, "recurrent"),
        ({"dropout": 1.5}, "dropout"),
        ({"epochs": 0}, "epochs"),
        ({"hiden": 3}, r"unknown parameter.*hiden"),
    ],
)
def test_bad_parameters_are_clear_errors(params, message):
    with pytest.raises(ConfigError, match=message):
        ClueAI(params)


def test_imagenet_without_weights_fails_before_training(store, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    with pytest.raises(ConfigError, match=r"looked for .*empty.*resnet18-f37072fd\.pth"):
        ClueAI({**FAST, "pretrained": "imagenet"}).fit(_episodes(1), _ctx(FeatureStore(tmp_path / "fs")))


def test_search_space_suggests_valid_parameters():
    trial = optuna.trial.FixedTrial({"lr": 3e-4, "hidden": 256, "dropout": 0.3, "batch_size": 8, "fusion_hidden": 128})
    suggested = ClueAI.search_space(trial)
    assert ClueAI(suggested).params.hidden == 256 and suggested["lr"] == 3e-4


def test_the_visual_stream_alone_fits_a_small_training_set(tmp_path):
    """Random VGG16 features, vision only, the paper's lr 1e-4: the standardised features are learnt
    (without the standardisation the same fit reached 24-38 % training accuracy)."""
    from clue_ai.testing.scenes import CLASSES as SCENE_CLASSES
    from clue_ai.testing.scenes import make_scene_dataset

    train = make_scene_dataset(3, seed=0)
    pre = PreprocessConfig(sample_hz=1.0, max_frames=6, image_size=112, window_s=12.0)
    ctx = MethodContext(classes=SCENE_CLASSES, features=FeatureStore(tmp_path / "fs"), preprocess=pre)
    method = ClueAI({"backbone": "vgg16", "pretrained": "random", "modalities": ["frames"], "epochs": 15,
                     "batch_size": 4})  # fmt: skip
    method.fit(train, ctx)
    accuracy = np.mean([p == e.label for p, e in zip(method.predict(train, ctx), train, strict=True)])
    assert accuracy >= 0.9, f"training accuracy {accuracy:.2f}"
    assert float(method.network.visual.std.min()) > 0 and method.network.visual.mean.abs().sum() > 0
