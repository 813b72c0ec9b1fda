"""Turning an :class:`~clue_ai.data.Episode` into model inputs: pure, deterministic functions.

Choices the paper leaves open, and what this module does:

* **Frame sampling.** The paper samples head-camera frames at 0.125 Hz. Targets are
  ``t_k = k / sample_hz`` from the episode start up to the identification time (the detection
  time; the end of the task for a nominal episode). Each target takes the latest frame recorded
  at or before it (what the robot had seen by then). Because episodes can be short relative to
  an 8 s period, the frame at the identification time is appended (``include_end_frame``), so the
  state that triggered detection is always seen. Frames after the identification time are never
  used. When more than ``max_frames`` remain, an evenly spaced subset that keeps the first and
  last is taken, preserving early indicators.
* **Crop and scale.** ``crop_box`` (x, y, width, height in pixels) or, by default, the centred
  square of side ``min(H, W)``; scaled to 224×224 with OpenCV's area interpolation.
* **Pixel-dropout noise** is a test-time *input transform*, never a method's business: the run
  pipeline hands ``predict_proba`` episodes whose frames are a :class:`NoisyFrames` view
  (:func:`with_pixel_dropout`), in which each pixel of the *recorded* frame (all three channels) is
  0 with probability ``p`` — the paper's "each pixel of the image is flipped to zero". Every
  consumer of the frames (the backbone's crop, IPCA's small image, the scene parser) therefore
  sees the same corrupted recording, and a method cannot forget to apply it. The mask depends
  only on (episode id, frame index, p) — each pixel's uniform draw on (:data:`NOISE_SEED`, episode
  id, frame index), dropped when below ``p`` — so any subset of frames gets the same noise, every
  run seed and method sees the same corrupted test set (one realisation per (episode, frame, p),
  extracted once), and the levels are nested: a pixel dropped at ``p`` is dropped at every larger
  level. The view's :attr:`NoisyFrames.transform` identity is what the feature store keys noisy
  features on.
  (Until 0.1 the mask was drawn on each method's own resized image instead; at the quick
  profile's 320×240 recordings the backbone's 240 → 224 resize makes the two nearly the same.)
* **MFCC.** Audio is resampled to ``audio_rate`` and a window of ``window_s`` seconds ending at
  the identification time is taken; shorter recordings are zero-padded at the *start*, longer
  ones cropped at the start, so the end (where an anomaly's sound is) is always kept. librosa's
  MFCC with ``n_mfcc`` coefficients, ``n_fft`` and ``hop_length`` then gives a fixed
  ``[n_mfcc, 1 + window_s * audio_rate // hop_length]`` matrix.
* **Gripper signals.** Openness and force are linearly interpolated onto a uniform grid of
  ``window_s * proprio_hz`` points over the same window; before the first sample the first value
  is held (the gripper's state before recording began).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from clue_ai.data.episode import Episode, FrameSource

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


class PreprocessConfig(BaseModel):
    """Preprocessing parameters; defaults follow the paper where it gives them (``sample_hz``, 224)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sample_hz: float = Field(0.125, gt=0, description="visual frame sampling rate (paper: 0.125 Hz)")
    max_frames: int = Field(16, ge=1, description="cap on sampled frames per episode")
    include_end_frame: bool = Field(True, description="append the frame at the identification time")
    crop_box: tuple[int, int, int, int] | None = Field(
        None, description="x, y, width, height in pixels; None = centred square"
    )
    image_size: int = Field(224, ge=16, description="side of the square backbone input")
    window_s: float = Field(24.0, gt=0, description="audio/gripper window ending at the identification time")
    audio_rate: int = Field(16000, gt=0, description="audio is resampled to this rate before MFCC")
    n_mfcc: int = Field(40, ge=1)
    n_fft: int = Field(1024, ge=16)
    hop_length: int = Field(512, ge=1)
    proprio_hz: float = Field(10.0, gt=0, description="rate of the uniform gripper grid")

    @model_validator(mode="after")
    def _positive_crop(self) -> PreprocessConfig:
        if self.crop_box is not None and (self.crop_box[2] <= 0 or self.crop_box[3] <= 0 or min(self.crop_box) < 0):
            raise ValueError(f"crop_box {self.crop_box} needs x, y >= 0 and width, height > 0")
        return self

    @property
    def mfcc_frames(self) -> int:
        return 1 + self.window_samples // self.hop_length

    @property
    def window_samples(self) -> int:
        return round(self.window_s * self.audio_rate)

    @property
    def proprio_steps(self) -> int:
        return max(1, round(self.window_s * self.proprio_hz))


def sample_frame_indices(
    frame_times: np.ndarray,
    end_time: float,
    sample_hz: float = 0.125,
    max_frames: int | None = None,
    include_end_frame: bool = True,
) -> np.ndarray:
    """Indices of the frames the visual stage sees, ascending, none later than ``end_time``."""
    times = np.asarray(frame_times, dtype=np.float64)
    usable = int(np.searchsorted(times, end_time, side="right"))
    if usable == 0:
        return np.array([0], dtype=np.int64) if len(times) else np.array([], dtype=np.int64)
    targets = np.arange(0.0, end_time + 1e-9, 1.0 / sample_hz)
    picked = np.searchsorted(times[:usable], targets, side="right") - 1
    picked = np.clip(picked, 0, usable - 1)
    if include_end_frame:
        picked = np.append(picked, usable - 1)
    picked = np.unique(picked)
    if max_frames is not None and len(picked) > max_frames:
        keep = np.unique(np.round(np.linspace(0, len(picked) - 1, max_frames)).astype(int))
        picked = picked[keep]
    return picked.astype(np.int64)


def crop_and_resize(
    frame: np.ndarray, crop_box: tuple[int, int, int, int] | None = None, size: int = 224
) -> np.ndarray:
    """Crop ``frame`` (``crop_box`` or the centred square) and scale it to ``size``×``size``."""
    height, width = frame.shape[:2]
    if crop_box is None:
        side = min(height, width)
        x, y, w, h = (width - side) // 2, (height - side) // 2, side, side
    else:
        x, y, w, h = crop_box
        if x + w > width or y + h > height:
            raise ValueError(f"crop_box {crop_box} does not fit a {width}x{height} frame")
    crop = frame[y : y + h, x : x + w]
    return cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)


def pixel_dropout(image: np.ndarray, p: float, rng: np.random.Generator) -> np.ndarray:
    """Set each pixel of an ``[H, W, C]`` image to zero with probability ``p`` (a copy)."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"pixel-dropout probability must be in [0, 1], got {p}")
    if p == 0.0:
        return image.copy()
    keep = rng.random(image.shape[:2]) >= p
    return image * keep[..., None].astype(image.dtype)


NOISE_SEED = 0x636C7565  # "clue"
"""The seed of the corrupted recording: fixed, not the run's, so that one realisation per (episode, frame, p)
serves every seed and method (their paired tests then compare them on the same corrupted test set, and
its features are extracted once). A different value is another draw of the noise."""


def noise_rng(seed: int, episode_id: str, frame_index: int) -> np.random.Generator:
    """The generator for one frame's noise: independent of which other frames are processed."""
    episode_key = int.from_bytes(hashlib.sha256(episode_id.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([int(seed), episode_key, int(frame_index)]))


@dataclass(frozen=True)
class PixelDropout:
    """Test-time noise: each recorded pixel is set to 0 with probability ``p``, seeded per frame
    (by :data:`NOISE_SEED` unless a test asks for another draw)."""

    p: float
    seed: int = NOISE_SEED

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"pixel-dropout probability must be in [0, 1], got {self.p}")

    @property
    def identity(self) -> dict[str, Any]:
        """What decides the noisy pixels (part of every cache key of noisy features)."""
        return {"pixel_dropout": float(self.p), "seed": int(self.seed)}

    def apply(self, image: np.ndarray, episode_id: str, frame_index: int) -> np.ndarray:
        return pixel_dropout(image, self.p, noise_rng(self.seed, episode_id, frame_index))


class NoisyFrames:
    """A read-only view of an episode's frames with :class:`PixelDropout` applied to each frame read."""

    def __init__(self, frames: FrameSource, dropout: PixelDropout, episode_id: str):
        if isinstance(frames, NoisyFrames):
            raise ValueError(f"episode {episode_id}: its frames already carry test-time noise")
        self.base = frames
        self.dropout = dropout
        self.episode_id = episode_id
        self.shape = tuple(frames.shape)

    @property
    def transform(self) -> dict[str, Any]:
        return self.dropout.identity

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: Any) -> np.ndarray:
        if isinstance(index, int | np.integer):
            position = int(index) % len(self)
            return self.dropout.apply(np.asarray(self.base[position]), self.episode_id, position)
        positions = np.arange(len(self))[index]
        return np.stack([self[int(i)] for i in np.atleast_1d(positions)])

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        stacked = self[slice(None)]
        return stacked if dtype is None else stacked.astype(dtype)


def with_pixel_dropout(episode: Episode, dropout: PixelDropout | None) -> Episode:
    """``episode`` with its frames seen through ``dropout`` (the same episode when None, p = 0 or no frames)."""
    if dropout is None or dropout.p == 0 or episode.frames is None:
        return episode
    return dataclasses.replace(episode, frames=NoisyFrames(episode.frames, dropout, episode.id))


def frames_transform(episode: Episode) -> dict[str, Any] | None:
    """The identity of the test-time transform on ``episode``'s frames (None for clean frames)."""
    return episode.frames.transform if isinstance(episode.frames, NoisyFrames) else None


def normalize_images(
    images: np.ndarray, mean: Sequence[float] = IMAGENET_MEAN, std: Sequence[float] = IMAGENET_STD
) -> np.ndarray:
    """uint8 ``[T, H, W, 3]`` RGB → float32 ``[T, 3, H, W]``, standardised with a backbone's input statistics
    (per channel, for 0..1 pixels; torchvision's ImageNet mean and std by default)."""
    scaled = images.astype(np.float32) / 255.0
    normalized = (scaled - np.asarray(mean, dtype=np.float32)) / np.asarray(std, dtype=np.float32)
    return np.ascontiguousarray(normalized.transpose(0, 3, 1, 2))


def sampled_indices(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    """The frame indices the visual stage sees for ``episode`` (cheap: timestamps only)."""
    episode.require(["frames"])
    return sample_frame_indices(
        episode.frame_times, episode.end_time, config.sample_hz, config.max_frames, config.include_end_frame
    )


def frame_image(episode: Episode, index: int, config: PreprocessConfig, size: int | None = None) -> np.ndarray:
    """Frame ``index`` as a method sees it: cropped (``crop_box`` or centred square) and scaled to
    ``size`` (default ``config.image_size``), uint8 ``[S, S, 3]``; noisy when the episode's frames are."""
    return crop_and_resize(episode.frames[int(index)], config.crop_box, size or config.image_size)


def visual_frames(episode: Episode, config: PreprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """The sampled frame indices and their images ``[T, S, S, 3]`` (see :func:`frame_image`)."""
    indices = sampled_indices(episode, config)
    return indices, np.stack([frame_image(episode, int(i), config) for i in indices])


def resample_audio(episode: Episode, rate: int) -> np.ndarray:
    """The episode's waveform (float32) at ``rate`` Hz."""
    import librosa  # imported here: librosa's first import compiles numba code (slow), only audio users pay it

    waveform = np.asarray(episode.audio, dtype=np.float32)
    if episode.sample_rate != rate:
        waveform = librosa.resample(waveform, orig_sr=episode.sample_rate, target_sr=rate)
    return waveform


def audio_window(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    """The ``window_s`` seconds of audio up to the identification time at ``audio_rate``, zero-padded at the start."""
    waveform = resample_audio(episode, config.audio_rate)
    end = min(len(waveform), round(episode.end_time * config.audio_rate))
    start = end - config.window_samples
    window = waveform[max(0, start) : end]
    if start < 0:
        window = np.concatenate([np.zeros(-start, dtype=np.float32), window])
    return window


def mfcc_features(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    """MFCC matrix ``[n_mfcc, config.mfcc_frames]`` of the audio window ending at identification."""
    import librosa

    episode.require(["audio"])
    window = audio_window(episode, config)
    mfcc = librosa.feature.mfcc(
        y=window, sr=config.audio_rate, n_mfcc=config.n_mfcc, n_fft=config.n_fft, hop_length=config.hop_length
    )
    return mfcc.astype(np.float32)


def resample_signals(times: np.ndarray, values: np.ndarray, end_time: float, window_s: float, steps: int) -> np.ndarray:
    """Signals ``[N, C]`` sampled at ``times`` → ``[C, steps]`` on a uniform grid over the window."""
    grid = np.linspace(end_time - window_s, end_time, steps, endpoint=True)
    values = np.asarray(values, dtype=np.float64)
    return np.stack([np.interp(grid, times, values[:, c]) for c in range(values.shape[1])]).astype(np.float32)


def proprio_features(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    """Gripper openness and force ``[2, proprio_steps]`` over the window ending at identification."""
    episode.require(["proprio"])
    return resample_signals(
        episode.proprio_times, episode.proprio, episode.end_time, config.window_s, config.proprio_steps
    )
