"""The feature store and the backbones behind it: keys, caching, safety, weights provenance."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torchvision

from clue_ai.errors import ConfigError
from clue_ai.features import (
    FEATURE_MAPS,
    BackboneSpec,
    FeatureStore,
    backbones,
    build_trunk,
    resolve_weights,
)
from clue_ai.preprocess import (
    PixelDropout,
    PreprocessConfig,
    frame_image,
    sampled_indices,
    visual_frames,
    with_pixel_dropout,
)
from tests.conftest import fake_checkpoint, make_episode

PRE = PreprocessConfig(sample_hz=1.0, max_frames=3, window_s=2.0)
RESNET = BackboneSpec(name="resnet18", pooling="avg", pretrained="random")
FP = "sha256:test"


def _loaded(episode, fingerprint=FP):
    """The episode as a dataset would hand it out: carrying its dataset's fingerprint."""
    episode.dataset_fingerprint = fingerprint
    return episode


@pytest.fixture
def episodes():
    return [_loaded(make_episode(f"ep{i}", "SAFE", seed=i, n_frames=4)) for i in range(3)]


def _noisy(episodes, p, seed):
    return [with_pixel_dropout(e, PixelDropout(p, seed)) for e in episodes]


@pytest.fixture(autouse=True)
def empty_torch_home(tmp_path, monkeypatch):
    """No test may see real ImageNet checkpoints: the hub cache is an empty folder."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))


def test_second_run_reads_everything_from_disk(tmp_path, episodes):
    first = FeatureStore(tmp_path / "fs", batch_size=4)
    features = first.visual(episodes, RESNET, PRE)
    assert [f.shape for f in features] == [(3, 512)] * 3
    assert first.stats.frames_extracted == 9 and first.stats.forward_passes == 3  # batches of 4, 4, 1
    assert first.stats.extract_seconds > 0
    second = FeatureStore(tmp_path / "fs")
    again = second.visual(episodes, RESNET, PRE)
    assert second.stats.forward_passes == 0 and second.stats.frames_extracted == 0
    assert second.stats.cache_hits == 9 and second.stats.extract_seconds == 0
    for a, b in zip(features, again, strict=True):
        np.testing.assert_array_equal(a, b)


def test_entries_are_per_frame_so_other_sampling_reuses_them(tmp_path, episodes):
    store = FeatureStore(tmp_path / "fs")
    store.visual(episodes, RESNET, PRE)
    store.reset_stats()
    more = PRE.model_copy(update={"max_frames": 4})
    store.visual(episodes, RESNET, more)
    assert store.stats.cache_hits == 9 and store.stats.frames_extracted == 3  # only the new frame of each episode


def test_features_are_those_of_the_preprocessed_images(tmp_path, episodes):
    store = FeatureStore(tmp_path / "fs")
    noisy = _noisy(episodes[:1], 0.3, 5)
    (features,) = store.visual(noisy, RESNET, PRE)
    indices, images = visual_frames(noisy[0], PRE)
    np.testing.assert_array_equal(indices, sampled_indices(episodes[0], PRE))
    for index, image in zip(indices, images, strict=True):
        np.testing.assert_array_equal(frame_image(noisy[0], index, PRE), image)
        assert not np.array_equal(frame_image(episodes[0], index, PRE), image)  # the noise reached the image
    np.testing.assert_allclose(features, store.forward(RESNET, images), rtol=1e-5, atol=1e-6)


def test_noise_has_its_own_entries_and_clean_ones_ignore_the_noise_seed(tmp_path, episodes):
    store = FeatureStore(tmp_path / "fs")
    clean = store.visual(episodes[:1], RESNET, PRE)[0]
    assert _noisy(episodes[:1], 0.0, 7)[0] is episodes[0]  # p = 0 is the clean episode itself
    store.reset_stats()
    noisy = store.visual(_noisy(episodes[:1], 0.5, 1), RESNET, PRE)[0]
    assert store.stats.frames_extracted == 3 and not np.allclose(clean, noisy)
    store.reset_stats()
    store.visual(_noisy(episodes[:1], 0.5, 1), RESNET, PRE)
    assert store.stats.frames_extracted == 0 and store.stats.cache_hits == 3
    store.visual(_noisy(episodes[:1], 0.5, 2), RESNET, PRE)
    assert store.stats.frames_extracted == 3


def test_a_damaged_entry_is_recomputed_and_temp_files_are_never_read(tmp_path, episodes):
    store = FeatureStore(tmp_path / "fs")
    reference = store.visual(episodes[:1], RESNET, PRE)[0]
    entries = sorted((tmp_path / "fs" / "visual").rglob("*.npz"))
    assert len(entries) == 3 and not list((tmp_path / "fs").rglob("*.tmp"))
    entries[0].write_bytes(entries[0].read_bytes()[:200])  # truncated
    (entries[1].parent / f".{entries[1].name}.dead.tmp").write_bytes(b"left by a killed writer")
    store.reset_stats()
    again = store.visual(episodes[:1], RESNET, PRE)[0]
    assert store.stats.frames_extracted == 1 and store.stats.cache_hits == 2
    np.testing.assert_array_equal(reference, again)


def test_without_a_fingerprint_frames_are_keyed_by_their_pixels(tmp_path, episodes):
    store = FeatureStore(tmp_path / "fs")
    in_memory = [make_episode(f"ep{i}", "SAFE", seed=i, n_frames=4) for i in range(3)]  # no fingerprint
    store.visual(in_memory, RESNET, PRE)
    store.reset_stats()
    renamed = make_episode("other-name", "SAFE", seed=0, n_frames=4)  # same pixels as ep0
    store.visual([renamed], RESNET, PRE)
    assert store.stats.frames_extracted == 0 and store.stats.cache_hits == 3


def test_mfcc_is_cached(tmp_path, episodes):
    store = FeatureStore(tmp_path / "fs")
    first = store.mfcc(episodes, PRE)
    assert first[0].shape == (PRE.n_mfcc, PRE.mfcc_frames) and store.stats.mfcc_computed == 3
    second = FeatureStore(tmp_path / "fs")
    again = second.mfcc(episodes, PRE)
    assert second.stats.mfcc_computed == 0 and second.stats.mfcc_hits == 3
    np.testing.assert_array_equal(first[1], again[1])


def test_computing_mfccs_counts_as_extraction_so_timings_do_not_depend_on_run_order(tmp_path, episodes, monkeypatch):
    """The first run to need an episode's MFCCs pays for them: that time is extraction, not training."""
    from clue_ai.features import store as store_module

    def slow_mfcc(episode, preprocess):
        time.sleep(0.05)
        return np.zeros((preprocess.n_mfcc, preprocess.mfcc_frames), dtype=np.float32)

    monkeypatch.setattr(store_module, "mfcc_features", slow_mfcc)
    store = FeatureStore(tmp_path / "fs")
    store.mfcc(episodes, PRE)
    assert store.stats.extract_seconds >= 0.05 * len(episodes)
    store.reset_stats()
    store.mfcc(episodes, PRE)  # cached now
    assert store.stats.mfcc_hits == len(episodes) and store.stats.extract_seconds < 0.05
    in_memory = [make_episode("loose", "SAFE", seed=0, n_frames=4)]  # no fingerprint: computed every time
    store.mfcc(in_memory, PRE)
    assert store.stats.extract_seconds >= 0.05


WORKER = textwrap.dedent(
    """
    import json, sys
    sys.path.insert(0, {root!r})
    from clue_ai.features import BackboneSpec, FeatureStore
    from clue_ai.preprocess import PreprocessConfig
    from tests.conftest import fake_checkpoint, make_episode
    episodes = [make_episode(f"ep{{i}}", "SAFE", seed=i, n_frames=4) for i in range(4)]
    for episode in episodes:
        episode.dataset_fingerprint = "sha256:test"
    store = FeatureStore({store!r}, batch_size=2)
    spec = BackboneSpec(name="resnet18", pooling="avg", pretrained="random")
    store.visual(episodes, spec, PreprocessConfig(sample_hz=1.0, max_frames=3, window_s=2.0))
    print(json.dumps(store.stats_dict()))
    """
)


def test_two_processes_extracting_at_once_share_the_work(tmp_path):
    script = WORKER.format(root=str(Path(__file__).resolve().parents[1]), store=str(tmp_path / "fs"))
    procs = [
        subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    stats = []
    for proc in procs:
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        stats.append(json.loads(out.strip().splitlines()[-1]))
    assert sum(s["frames_extracted"] for s in stats) == 12  # every frame extracted exactly once
    assert all(s["frames_extracted"] + s["cache_hits"] == 12 for s in stats)
    assert len(list((tmp_path / "fs" / "visual").rglob("*.npz"))) == 12


@pytest.mark.parametrize(
    ("name", "pooling"),
    [("vgg16", "auto"), ("alexnet", "auto"), ("resnet18", "none"), ("resnet18", "auto"), ("resnet101", "none")],
)
def test_each_backbone_gives_the_papers_width(tmp_path, name, pooling):
    spec = BackboneSpec(name=name, pooling=pooling, pretrained="random")
    channels, height, width = FEATURE_MAPS[name]
    expected = channels if (pooling == "auto" and name.startswith("resnet")) else channels * height * width
    assert spec.feature_dim() == expected
    store = FeatureStore(tmp_path / "fs")
    features = store.visual([_loaded(make_episode("one", n_frames=1))], spec, PRE)[0]
    assert features.shape == (1, expected) and np.isfinite(features).all() and features.std() > 0


def test_random_init_is_seeded(tmp_path):
    one = build_trunk(resolve_weights(BackboneSpec(name="alexnet", pretrained="random", init_seed=3)))
    two = build_trunk(resolve_weights(BackboneSpec(name="alexnet", pretrained="random", init_seed=3)))
    three = build_trunk(resolve_weights(BackboneSpec(name="alexnet", pretrained="random", init_seed=4)))
    torch.testing.assert_close(one.state_dict(), two.state_dict())
    assert not torch.equal(one.layers[0][0].weight, three.layers[0][0].weight)
    assert resolve_weights(BackboneSpec(name="alexnet", pretrained="random")).provenance["init_seed"] == 0


def test_imagenet_without_weights_says_where_it_looked(tmp_path):
    with pytest.raises(ConfigError, match=r"torch-home.*alexnet-owt-7be5be79\.pth"):
        resolve_weights(BackboneSpec(name="alexnet", pretrained="imagenet"))


def test_auto_without_weights_warns_once_and_uses_seeded_random(caplog, monkeypatch):
    monkeypatch.setattr(backbones, "_WARNED", set())
    with caplog.at_level(logging.WARNING):
        resolved = resolve_weights(BackboneSpec(name="alexnet", pretrained="auto"))
        resolve_weights(BackboneSpec(name="alexnet", pretrained="auto", init_seed=3))
    assert resolved.provenance["weights"] == "random" and resolved.path is None
    assert caplog.text.count("RANDOM backbone weights") == 1  # once per backbone and process


def test_imagenet_reads_a_verified_checkpoint_from_the_weights_dir_or_the_hub_cache(tmp_path, monkeypatch):
    weights_dir = tmp_path / "weights"
    path = fake_checkpoint(weights_dir, "alexnet", monkeypatch)
    with pytest.raises(ConfigError, match="not found"):
        resolve_weights(BackboneSpec(name="alexnet", pretrained="imagenet"))  # not in the hub cache
    resolved = resolve_weights(BackboneSpec(name="alexnet", pretrained="imagenet"), weights_dir)
    assert resolved.provenance["weights"] == "IMAGENET1K_V1" and resolved.path == path
    assert resolved.provenance["sha256"].startswith(path.stem.rsplit("-", 1)[1])
    auto = resolve_weights(BackboneSpec(name="alexnet", pretrained="auto"), weights_dir)
    assert auto.identity == resolved.identity
    trunk = build_trunk(resolved)
    torch.testing.assert_close(trunk.layers[0][0].weight, torch.load(path)["features.0.weight"])
    assert trunk.gradcam_layer is trunk.layers[0][10]  # AlexNet's last convolution
    hub = backbones.hub_checkpoint("alexnet")  # the patched file name
    assert hub.is_relative_to(tmp_path / "torch-home")
    hub.parent.mkdir(parents=True)
    path.rename(hub)
    assert resolve_weights(BackboneSpec(name="alexnet", pretrained="imagenet")).path == hub
    hub.write_bytes(hub.read_bytes()[:-10])  # truncated: its hash no longer matches its name
    with pytest.raises(ConfigError, match=r"SHA-256 .* does not start with"):
        resolve_weights(BackboneSpec(name="alexnet", pretrained="imagenet"))


def test_weights_path_loads_a_local_state_dict(tmp_path):
    path = tmp_path / "mine.pth"
    torch.save(torchvision.models.resnet18().state_dict(), path)
    resolved = resolve_weights(BackboneSpec(name="resnet18", weights_path=str(path)))
    assert resolved.provenance["source"] == "weights_path" and len(resolved.provenance["sha256"]) == 64
    with pytest.raises(ConfigError, match="does not exist"):
        resolve_weights(BackboneSpec(name="resnet18", weights_path=str(tmp_path / "missing.pth")))
    with pytest.raises(ConfigError, match="choose one"):
        resolve_weights(BackboneSpec(name="resnet18", weights_path=str(path), pretrained="random"))
    bad = tmp_path / "wrong.pth"
    torch.save({"not": torch.zeros(1)}, bad)
    with pytest.raises(ConfigError, match="cannot load resnet18 weights"):
        build_trunk(resolve_weights(BackboneSpec(name="resnet18", weights_path=str(bad))))


def test_a_worker_does_not_repeat_the_warnings_its_driver_printed(caplog, monkeypatch):
    """The runner hands its workers the backbones it warned about (RunEnv.warned_backbones)."""
    monkeypatch.setattr(backbones, "_WARNED", set())
    with caplog.at_level(logging.WARNING):
        resolve_weights(BackboneSpec(name="alexnet", pretrained="auto"))
    driver = backbones.random_fallback_warnings()
    assert driver == ("alexnet",) and caplog.text.count("RANDOM backbone weights") == 1
    monkeypatch.setattr(backbones, "_WARNED", set())  # a fresh worker process
    backbones.count_as_warned(driver)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        resolve_weights(BackboneSpec(name="alexnet", pretrained="auto"))
        resolve_weights(BackboneSpec(name="vgg16", pretrained="auto"))
    assert caplog.text.count("RANDOM backbone weights") == 1 and "vgg16" in caplog.text  # only the new one
