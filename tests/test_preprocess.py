"""Preprocessing: frame sampling, crop, pixel dropout, MFCC and gripper resampling."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from pydantic import ValidationError

from clue_ai.pipeline import Pipeline
from clue_ai.preprocess import (
    NOISE_SEED,
    PixelDropout,
    PreprocessConfig,
    crop_and_resize,
    frames_transform,
    mfcc_features,
    noise_rng,
    normalize_images,
    pixel_dropout,
    proprio_features,
    sample_frame_indices,
    visual_frames,
    with_pixel_dropout,
)
from tests.conftest import make_episode


def test_sampling_follows_rate_and_stops_at_detection():
    times = np.arange(0, 60, 0.5)  # 2 Hz camera for 60 s
    picked = sample_frame_indices(times, end_time=30.2, sample_hz=0.125, include_end_frame=False)
    np.testing.assert_array_equal(times[picked], [0, 8, 16, 24])
    with_end = sample_frame_indices(times, end_time=30.2, sample_hz=0.125)
    np.testing.assert_array_equal(times[with_end], [0, 8, 16, 24, 30])
    assert times[with_end].max() <= 30.2


def test_sampling_takes_the_latest_frame_before_each_target():
    times = np.array([0.3, 2.9, 5.1, 7.6, 8.4, 12.0])
    picked = sample_frame_indices(times, end_time=12.0, sample_hz=0.25, include_end_frame=False)
    # targets 0, 4, 8, 12 -> nothing before 0 (first frame), 2.9, 7.6, 12.0
    np.testing.assert_array_equal(times[picked], [0.3, 2.9, 7.6, 12.0])


def test_sampling_cap_keeps_first_and_last_evenly():
    times = np.arange(0, 100.0)
    picked = sample_frame_indices(times, end_time=99, sample_hz=1.0, max_frames=5)
    np.testing.assert_array_equal(picked, [0, 25, 50, 74, 99])


def test_visual_frames_never_use_frames_after_detection():
    episode = make_episode(label="OTA", n_frames=20, frame_hz=1.0, anomaly_time=5.0, detection_time=9.5)
    config = PreprocessConfig(sample_hz=0.5, max_frames=50)
    indices, images = visual_frames(episode, config)
    assert episode.frame_times[indices].max() <= 9.5
    np.testing.assert_array_equal(indices, [0, 2, 4, 6, 8, 9])
    assert images.shape == (6, 224, 224, 3) and images.dtype == np.uint8


def test_centre_crop_and_explicit_crop_box():
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, 8:56] = 200  # the centred 48x48 square
    np.testing.assert_array_equal(crop_and_resize(frame, None, 24), np.full((24, 24, 3), 200, np.uint8))
    box = crop_and_resize(frame, (0, 0, 8, 48), 16)
    assert box.shape == (16, 16, 3) and box.max() == 0
    with pytest.raises(ValueError, match="does not fit"):
        crop_and_resize(frame, (60, 0, 10, 10), 16)


@pytest.mark.parametrize("p", [0.1, 0.3, 0.8])
def test_pixel_dropout_rate_matches_p(p):
    image = np.full((224, 224, 3), 255, np.uint8)
    noisy = pixel_dropout(image, p, np.random.default_rng(0))
    zeroed = np.all(noisy == 0, axis=2)
    assert np.all(noisy[~zeroed] == 255), "a pixel is dropped in all channels or none"
    assert zeroed.mean() == pytest.approx(p, abs=0.01)


def test_pixel_dropout_is_reproducible_per_frame():
    image = np.full((32, 32, 3), 9, np.uint8)
    a = pixel_dropout(image, 0.5, noise_rng(7, "ep", 3))
    b = pixel_dropout(image, 0.5, noise_rng(7, "ep", 3))
    c = pixel_dropout(image, 0.5, noise_rng(7, "ep", 4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    with pytest.raises(ValueError, match="probability"):
        pixel_dropout(image, 1.5, noise_rng(0, "ep", 0))


def test_noise_does_not_depend_on_which_frames_are_sampled():
    episode = with_pixel_dropout(make_episode(n_frames=10), PixelDropout(0.4, seed=1))
    dense, dense_images = visual_frames(episode, PreprocessConfig(sample_hz=1.0, max_frames=20))
    sparse, sparse_images = visual_frames(episode, PreprocessConfig(sample_hz=0.25, max_frames=20))
    for k, index in enumerate(sparse):
        np.testing.assert_array_equal(sparse_images[k], dense_images[list(dense).index(index)])


def test_the_noisy_view_drops_recorded_pixels_and_leaves_the_episode_alone():
    clean = make_episode(n_frames=3, size=(64, 64))
    clean.frames[:] = 200
    noisy = with_pixel_dropout(clean, PixelDropout(0.5, seed=2))
    assert frames_transform(noisy) == {"pixel_dropout": 0.5, "seed": 2} and frames_transform(clean) is None
    frame = noisy.frames[1]
    assert frame.shape == (64, 64, 3) and 0.4 < np.all(frame == 0, axis=2).mean() < 0.6
    assert np.all(clean.frames[1] == 200)  # a view: the recording itself is untouched
    np.testing.assert_array_equal(noisy.frames[1], frame)  # the same mask every time it is read
    np.testing.assert_array_equal(np.asarray(noisy.frames)[1], frame)
    assert with_pixel_dropout(clean, PixelDropout(0.0, seed=2)) is clean
    with pytest.raises(ValueError, match="already carry"):
        with_pixel_dropout(noisy, PixelDropout(0.1, seed=3))


def test_the_levels_of_a_sweep_corrupt_one_recording_further():
    clean = make_episode(n_frames=2, size=(64, 64))
    clean.frames[:] = 200
    dropped = {p: np.all(with_pixel_dropout(clean, PixelDropout(p)).frames[1] == 0, axis=2) for p in (0.2, 0.6)}
    assert PixelDropout(0.2).seed == NOISE_SEED
    assert np.all(dropped[0.6][dropped[0.2]]) and dropped[0.6].sum() > dropped[0.2].sum()


class _SeesTheTestSet:
    """A fitted method's stand-in: remembers the frames and their transform each ``predict_proba`` was handed."""

    def __init__(self) -> None:
        self.classes_ = ["SAFE", "LOC"]
        self.seen: list[tuple[dict | None, np.ndarray]] = []

    def predict_proba(self, episodes, ctx) -> np.ndarray:
        self.seen += [(frames_transform(e), np.asarray(e.frames)) for e in episodes]
        return np.full((len(episodes), 2), 0.5)


def test_every_seed_is_tested_on_the_same_corrupted_recording():
    test = [make_episode(f"ep{i}", "SAFE", seed=i, n_frames=3) for i in range(2)]
    pipeline = Pipeline(SimpleNamespace(classes=["SAFE", "LOC"]), None, "cpu")
    by_seed = []
    for seed in (0, 7):
        method = _SeesTheTestSet()
        pipeline.evaluate(method, test, seed, noise_levels=(0.0, 0.5))
        by_seed.append(method.seen)
    for (transform_a, frames_a), (transform_b, frames_b) in zip(*by_seed, strict=True):
        assert transform_a == transform_b and transform_a in (None, {"pixel_dropout": 0.5, "seed": NOISE_SEED})
        np.testing.assert_array_equal(frames_a, frames_b)
    assert not np.array_equal(by_seed[0][0][1], by_seed[0][2][1])  # the noise reached the frames


def test_normalisation_layout_and_statistics():
    images = np.full((2, 4, 4, 3), 255, np.uint8)
    out = normalize_images(images)
    assert out.shape == (2, 3, 4, 4) and out.dtype == np.float32
    assert out[0, 0, 0, 0] == pytest.approx((1 - 0.485) / 0.229)  # torchvision's ImageNet statistics by default
    lite = normalize_images(images, mean=(127 / 255,) * 3, std=(128 / 255,) * 3)  # EfficientNet-Lite's
    assert lite[1, 2, 3, 3] == pytest.approx((255 - 127) / 128)


def test_mfcc_shape_is_fixed_and_keeps_the_end():
    config = PreprocessConfig(window_s=4.0, n_mfcc=20, hop_length=256)
    short = make_episode(n_frames=2, sample_rate=8000)  # 2 s of audio: padded at the start
    long = make_episode(n_frames=12, sample_rate=8000)  # 12 s: cropped at the start
    for episode in (short, long):
        mfcc = mfcc_features(episode, config)
        assert mfcc.shape == (20, config.mfcc_frames) == (20, 1 + 4 * 16000 // 256)
        assert np.all(np.isfinite(mfcc))
    # the padded start of the short episode is silence: its energy coefficient is far lower
    padded = mfcc_features(short, config)
    assert padded[0, :50].mean() < padded[0, -50:].mean() - 100


def test_mfcc_window_ends_at_detection_time():
    episode = make_episode(label="OTA", n_frames=10, sample_rate=8000, anomaly_time=5.0, detection_time=6.0)
    episode.audio[int(6.5 * 8000) :] = 0.0  # silence after detection must not matter...
    config = PreprocessConfig(window_s=2.0)
    before = mfcc_features(episode, config)
    episode.audio[int(6.5 * 8000) :] = 1.0  # ...whatever it holds
    np.testing.assert_array_equal(before, mfcc_features(episode, config))


def test_proprio_resampled_on_uniform_grid():
    episode = make_episode(label="LOC", n_frames=10, proprio_hz=50.0, anomaly_time=4.0, detection_time=8.0)
    episode.proprio[:, 0] = np.clip(episode.proprio_times / 10.0, 0, 1)  # openness ramps with time
    config = PreprocessConfig(window_s=4.0, proprio_hz=5.0)
    out = proprio_features(episode, config)
    assert out.shape == (2, 20)
    np.testing.assert_allclose(out[0], np.linspace(0.4, 0.8, 20), atol=1e-6)


def test_proprio_before_recording_holds_first_value():
    episode = make_episode(n_frames=2, proprio_hz=10.0)  # 2 s of gripper data, window 10 s
    out = proprio_features(episode, PreprocessConfig(window_s=10.0, proprio_hz=2.0))
    assert np.all(out[:, :15] == episode.proprio[0][:, None])


def test_config_validation_names_field():
    with pytest.raises(ValidationError, match="sample_hz"):
        PreprocessConfig(sample_hz=0)
    with pytest.raises(ValidationError, match="crop_box"):
        PreprocessConfig(crop_box=(0, 0, 0, 10))
    with pytest.raises(ValidationError, match="unknown"):
        PreprocessConfig(unknown=1)
