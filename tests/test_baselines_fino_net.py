"""FINO-Net: the arm-in-view frame selection, RGB-D inputs, the depth setting, the contract, binary labels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from baselines.fino_net import AudioCNN, arm_in_view, select_frames, visual_side
from clue_ai.errors import ConfigError, DataError
from clue_ai.methods import Method, MethodContext, make_method
from clue_ai.testing import check_method
from clue_ai.testing.scenes import CLASSES, HEIGHT, WIDTH, make_scene_dataset, make_scene_episode

QUICK = {"image_size": 40, "channels": [8, 16, 16], "dense": 32, "audio_filters": 8, "audio_kernel": 8,
         "epochs": 12, "lr": 3e-3, "batch_size": 8}  # fmt: skip
TINY = {**QUICK, "epochs": 1}
BACKGROUND_MM, ARM_MM = 1000, 600


def with_depth(episode, arm_from: float = 3.0, arm_until: float = 9.0):
    """``episode`` with a depth stream: the table at 1 m, the arm (a 600 mm square) in view in [arm_from, arm_until)."""
    depth = np.full((len(episode.frame_times), HEIGHT, WIDTH), BACKGROUND_MM, np.uint16)
    arm = (episode.frame_times >= arm_from) & (episode.frame_times < arm_until)
    depth[arm, 10:40, 30:60] = ARM_MM
    depth[:, :3, :] = 0  # a strip without readings in every frame
    return dataclasses.replace(episode, depth=depth)


def test_arm_in_view_ignores_missing_readings():
    depth = np.full((30, 20, 20), BACKGROUND_MM, np.uint16)
    depth[6:24, 5:15, 5:15] = ARM_MM
    depth[2, :10] = 0  # half a frame without readings: its valid pixels are still the table
    depth[27] = 0  # a frame without any reading
    expected = np.zeros(30, bool)
    expected[6:24] = True
    np.testing.assert_array_equal(arm_in_view(depth, drop_mm=5.0), expected)
    np.testing.assert_array_equal(arm_in_view(np.zeros((4, 3, 3)), 5.0), np.zeros(4, bool))


def test_selection_takes_four_frames_from_the_first_and_the_last_third_of_the_arm_frames():
    in_view = np.zeros(30, bool)
    in_view[6:24] = True  # 18 frames: thirds 6..11, 12..17, 18..23
    picked = select_frames(in_view, 30, per_third=4, min_view=4)
    np.testing.assert_array_equal(picked, [6, 8, 9, 11, 18, 20, 21, 23])
    # too few arm frames, or no depth: the thirds of all frames (0..9 and 20..29)
    few = np.zeros(30, bool)
    few[[4, 5]] = True
    np.testing.assert_array_equal(select_frames(few, 30, 4, min_view=4), [0, 3, 6, 9, 20, 23, 26, 29])
    np.testing.assert_array_equal(select_frames(None, 30, 4), [0, 3, 6, 9, 20, 23, 26, 29])
    assert len(select_frames(None, 2, 4)) == 8  # a short episode repeats frames


@pytest.fixture(scope="module")
def depth_scenes():
    return [with_depth(make_scene_episode(label, seed=k)) for label in CLASSES for k in range(2)]


@pytest.fixture
def ctx() -> MethodContext:
    return MethodContext(classes=CLASSES, seed=0)


def test_depth_is_a_fourth_channel_and_picks_the_arm_frames(depth_scenes, ctx, tmp_path):
    method = make_method("fino-net", TINY).fit(depth_scenes, ctx)
    assert method.uses_depth is True
    assert method._net.blocks[0][0].in_channels == 4
    episode = depth_scenes[0]  # 2 Hz frames; the arm is in view from 3 s (frame 6) until 9 s (frame 17)
    np.testing.assert_array_equal(method.frame_indices(episode), [6, 7, 8, 9, 14, 15, 16, 17])
    frames = method.episode_frames(episode, ctx.preprocess)
    assert frames.shape == (8, 4, 40, 40)
    assert frames[:, 3].max() == pytest.approx(1.0)  # depth over the frame's largest reading
    assert np.isclose(frames[:, 3], ARM_MM / BACKGROUND_MM, atol=0.01).mean() > 0.1  # the arm, at 0.6 of the table
    proba = method.predict_proba(depth_scenes, ctx)
    loaded, _ = Method.load(method.save(tmp_path / "model"))
    assert loaded.uses_depth is True
    np.testing.assert_array_equal(loaded.predict_proba(depth_scenes, ctx), proba)
    with pytest.raises(DataError, match="trained with depth") as raised:
        method.predict_proba([dataclasses.replace(episode, depth=None)], ctx)
    assert episode.id in str(raised.value)


def test_depth_setting(depth_scenes, ctx):
    lacking = [dataclasses.replace(depth_scenes[0], depth=None, id="no-depth"), *depth_scenes[1:]]
    auto = make_method("fino-net", TINY).fit(lacking, ctx)
    assert auto.uses_depth is False and auto._net.blocks[0][0].in_channels == 3
    assert auto.episode_frames(depth_scenes[0], ctx.preprocess).shape == (8, 3, 40, 40)
    off = make_method("fino-net", {**TINY, "depth": "off"}).fit(depth_scenes, ctx)
    assert off.uses_depth is False
    with pytest.raises(DataError, match="depth=on") as raised:
        make_method("fino-net", {**TINY, "depth": "on"}).fit(lacking, ctx)
    assert "no-depth" in str(raised.value) and depth_scenes[1].id not in str(raised.value)


def test_binary_labels(ctx):
    episodes = make_scene_dataset(1, seed=3)
    for episode in episodes:
        episode.label = "success" if episode.label == "SAFE" else "failure"
    binary = dataclasses.replace(ctx, classes=["success", "failure"])
    method = make_method("fino-net", {**TINY, "class_weight": "balanced"}).fit(episodes, binary)
    proba = method.predict_proba(episodes, binary)
    assert proba.shape == (7, 2) and method._net.head[-1].out_features == 2


def test_the_third_block_keeps_a_map():
    assert [visual_side(s) for s in (36, 40, 48, 64, 224)] == [1, 1, 2, 4, 24]  # 24: their 128×24×24 embedding
    with pytest.raises(ConfigError, match="image_size"):
        make_method("fino-net", {"image_size": 32})


def test_audio_cnn_computes_their_conv2d_network_as_1d_convolutions():
    torch.manual_seed(0)
    audio = AudioCNN(n_mfcc=13, filters=6, kernel=5)
    theirs = nn.Sequential(*audio, nn.AdaptiveMaxPool2d(1), nn.Flatten())  # their AudioCNN, the same modules
    mfcc = torch.randn(3, 40, 13)
    ours_out, their_out = audio(mfcc), theirs(mfcc[:, None])
    torch.testing.assert_close(ours_out, their_out)
    weights = torch.randn_like(ours_out)
    ours_grads = torch.autograd.grad((ours_out * weights).sum(), list(audio.parameters()))
    their_grads = torch.autograd.grad((their_out * weights).sum(), list(audio.parameters()))
    for ours, their in zip(ours_grads, their_grads, strict=True):
        torch.testing.assert_close(ours, their)
    assert {k: tuple(v.shape) for k, v in audio.state_dict().items()} == {
        "0.weight": (6, 1, 5, 13),
        "0.bias": (6,),
        "2.weight": (6, 6, 5, 1),
        "2.bias": (6,),
    }  # their Conv2d weights: a saved model loads


def test_passes_check_method(tmp_path):
    check_method("fino-net", QUICK, workdir=tmp_path)
