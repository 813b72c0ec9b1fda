"""bf16 feature extraction: close to fp32, resolved per device, part of the store key and of provenance."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clue_ai.cluenet import ClueAI
from clue_ai.errors import ConfigError
from clue_ai.features import BackboneSpec, FeatureStore, backbones, resolve_precision
from clue_ai.methods import MethodContext
from clue_ai.preprocess import PreprocessConfig
from clue_ai.testing.scenes import CLASSES, make_scene_dataset
from tests.conftest import make_episode

PRE = PreprocessConfig(sample_hz=1.0, max_frames=2, window_s=2.0)
FP = "sha256:test"


@pytest.fixture(autouse=True)
def empty_torch_home(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize(("name", "pooling"), [("resnet18", "avg"), ("vgg16", "none")])
def test_bf16_features_are_within_2_percent_of_fp32(tmp_path, name, pooling):
    images = np.stack([make_episode("e", seed=s, n_frames=1, size=(224, 224)).frames[0] for s in range(2)])
    store = FeatureStore(tmp_path / "fs", device="cpu")
    specs = {p: BackboneSpec(name=name, pooling=pooling, pretrained="random", precision=p) for p in ("fp32", "bf16")}
    fp32, bf16 = (store.forward(specs[p], images) for p in ("fp32", "bf16"))
    assert fp32.dtype == bf16.dtype == np.float32 and fp32.shape == bf16.shape
    assert 0 < relative_error(bf16, fp32) <= 0.02  # bf16 really ran (not identical) and stayed close


def test_auto_resolves_per_device(monkeypatch):
    monkeypatch.setattr(backbones, "cpu_bf16_units", lambda: ("amx_bf16",))
    assert resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr(backbones, "cpu_bf16_units", lambda: ())
    assert resolve_precision("auto", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16" and resolve_precision("fp32", "cpu") == "fp32"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert resolve_precision("auto", "cuda") == "bf16"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert resolve_precision("auto", "cuda") == "fp32"
    with pytest.raises(ConfigError, match="does not support bfloat16"):
        resolve_precision("bf16", "cuda:0")


def test_the_resolved_precision_keys_the_store_and_is_in_the_provenance(tmp_path, monkeypatch):
    monkeypatch.setattr(backbones, "cpu_bf16_units", lambda: ("avx512_bf16",))
    store = FeatureStore(tmp_path / "fs", device="cpu")
    auto, fp32, bf16 = (
        BackboneSpec(name="resnet18", pretrained="random", precision=p) for p in ("auto", "fp32", "bf16")
    )
    assert store.resolve(auto).provenance["precision"] == "bf16" == store.precision(bf16)
    assert store.resolve(fp32).provenance["precision"] == "fp32"
    assert store.visual_key(FP, auto, PRE) == store.visual_key(FP, bf16, PRE) != store.visual_key(FP, fp32, PRE)
    assert store.resolve(auto).identity == store.resolve(fp32).identity  # same weights: a model accepts either
    episodes = [make_episode("ep0", n_frames=2)]
    episodes[0].dataset_fingerprint = FP
    store.visual(episodes, auto, PRE)
    store.visual(episodes, bf16, PRE)
    assert store.stats.frames_extracted == 2 and store.stats.cache_hits == 2  # auto and bf16 share entries
    store.visual(episodes, fp32, PRE)
    assert store.stats.frames_extracted == 4


def test_a_quick_fit_predicts_the_same_with_both_precisions(tmp_path):
    """A trained model decides the same from bf16 as from fp32 features; fits on either precision agree.

    Training amplifies any input difference (as a different thread count would), so the two fits are
    compared by agreement on the test set, the fp32 model's decisions on bf16 test features exactly.
    """
    train, test = make_scene_dataset(2, seed=0), make_scene_dataset(1, seed=100)
    params = {"backbone": "resnet18", "pretrained": "random", "epochs": 20, "lr": 3e-3, "batch_size": 4}
    params |= {"hidden": 128, "fusion_hidden": 128}
    store = FeatureStore(tmp_path / "fs", device="cpu")
    ctx = MethodContext(classes=CLASSES, features=store, preprocess=PRE, seed=3)
    fitted = {}
    for precision in ("fp32", "bf16"):
        fitted[precision] = ClueAI({**params, "precision": precision})
        fitted[precision].fit(train, ctx)
        assert fitted[precision].provenance["precision"] == precision
    fp32 = fitted["fp32"].predict(test, ctx)
    fitted["fp32"].params = fitted["fp32"].params.model_copy(update={"precision": "bf16"})
    assert fitted["fp32"].predict(test, ctx) == fp32  # the same decisions from bf16 test features
    agree = np.mean([a == b for a, b in zip(fp32, fitted["bf16"].predict(test, ctx), strict=True)])
    assert agree >= 5 / 7  # separate fits diverge as with another thread count; the exact check is the line above


def test_the_lstm_input_projection_in_bf16_stays_close_and_keeps_fp32_weights():
    from clue_ai.cluenet.network import Recurrent

    torch.manual_seed(0)
    fp32 = Recurrent(300, 32, "lstm")
    bf16 = Recurrent(300, 32, "lstm", projection="bf16")
    bf16.load_state_dict(fp32.state_dict())
    x, lengths = torch.randn(3, 5, 300), torch.tensor([5, 3, 1])
    (out32, _), (out16, last16) = fp32(x, lengths), bf16(x, lengths)
    assert out16.dtype == torch.float32 and relative_error(out16.detach().numpy(), out32.detach().numpy()) < 0.02
    last16.sum().backward()
    assert bf16.weight_ih.grad.dtype == torch.float32 and bf16.weight_ih.dtype == torch.float32
    assert (out16[1, 3:] == 0).all()  # padding stays out of the recurrence


def test_the_projection_parameter_reaches_the_network_and_the_run_identity(tmp_path, monkeypatch):
    """``projection: auto`` resolves per device like the extraction precision, and the runs record it."""
    train = make_scene_dataset(1, seed=0)
    store = FeatureStore(tmp_path / "fs", device="cpu")
    ctx = MethodContext(classes=CLASSES, features=store, preprocess=PRE, seed=0)
    params = {"backbone": "resnet18", "pretrained": "random", "epochs": 1, "hidden": 16, "fusion_hidden": 16}
    for units, expected in (((), "fp32"), (("amx_bf16",), "bf16")):
        monkeypatch.setattr(backbones, "cpu_bf16_units", lambda units=units: units)
        method = ClueAI({**params, "projection": "auto"})
        assert method.resolved_weights(store)["projection"] == expected
        method.fit(train, ctx)
        assert method.network.visual.recurrent.projection == expected
    assert ClueAI(params).resolved_weights(store)["projection"] == "fp32"  # the paper's default


def test_trunk_mode_resolution(monkeypatch):
    """auto: compiled on a CPU with a C++ compiler, eager without one and on CUDA; compiled without one is refused."""
    from clue_ai.features.backbones import resolve_trunk_mode

    assert resolve_trunk_mode("auto", "cpu") == "eager"  # the tests' CXX names no compiler (conftest)
    with pytest.raises(ConfigError, match="C\\+\\+ compiler"):
        resolve_trunk_mode("compiled", "cpu")
    monkeypatch.setattr(backbones, "cxx_compiler", lambda: "/usr/bin/c++")
    assert resolve_trunk_mode("auto", "cpu") == "compiled" == resolve_trunk_mode("compiled", "cpu")
    assert resolve_trunk_mode("auto", "cuda") == "eager" == resolve_trunk_mode("eager", "cpu")


def test_the_compiled_trunk_keys_its_own_entries_and_does_not_depend_on_the_batch(tmp_path, compiled_trunks):
    """Compiled features sit beside eager ones (folded batch norms change ResNet features slightly), are
    the same whatever batch a frame is extracted in, and stay within bf16's error of the eager ones. In the
    precision ``auto`` runs on this CPU: bf16 where it has bf16 units, fp32 on the AVX2 kind, which emulates
    bf16 (the test took 63 s there in bf16) and never compiles a bf16 trunk."""
    episodes = [make_episode(f"e{i}", seed=i, n_frames=4) for i in range(3)]
    pre = PreprocessConfig(sample_hz=1.0, max_frames=4)
    native = resolve_precision("auto", "cpu")
    compiled = BackboneSpec(name="resnet18", pretrained="random", precision=native, trunk="auto")
    eager = compiled.model_copy(update={"trunk": "eager"})
    store = FeatureStore(tmp_path / "fs", device="cpu", batch_size=5)
    assert store.trunk_mode(compiled) == "compiled" and store.resolve(compiled).provenance["trunk"] == "compiled"
    batched = store.visual(episodes, compiled, pre)  # 12 frames in batches of 5, 5, 2: the last episode's split
    # alone, its 4 frames in one batch (not of 1: torch.compile specialises size 1, a third compile for nothing)
    alone = FeatureStore(tmp_path / "other", device="cpu", batch_size=4).visual(episodes[-1:], compiled, pre)
    np.testing.assert_array_equal(alone[0], batched[-1])
    reference = store.visual(episodes, eager, pre)
    assert store.stats.frames_extracted == 24  # the eager features are not read from the compiled entries
    for got, want in zip(batched, reference, strict=True):
        assert relative_error(got, want) < 0.02
