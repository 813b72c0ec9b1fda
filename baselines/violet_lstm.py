"""Violet-LSTM: the authors' earlier symbol-based, early-fusion LSTM (Altan et al. 2021) as a baseline.

Unlike CLUE-AI, the earlier method did not learn from pixels: a scene-interpretation system turned
each frame into symbols, which were fused *early* — per time step, in one vector — with
proprioceptive and auditory features and classified by an LSTM. Here:

* **Time steps.** ``k / sample_hz`` from the start up to the identification time, plus that time
  (default 1 Hz: denser than CLUE-AI's 0.125 Hz, because the symbols describe *changes* — a shift,
  a fall, a disappearance — which need frames close together); above ``max_steps``, an evenly
  spaced subset keeping the first and last (``clue_ai.preprocess.sample_frame_indices``). The
  steps are the same whichever streams are used.
* **Visual symbols** (``frames``): at each step, the latest frame recorded at or before it, cropped
  like every method's (``ctx.preprocess.crop_box``) and parsed at ``parse_size``×``parse_size``
  (test-time noise arrives in the episodes' frames), becomes the 20 symbols of
  :data:`baselines.scene.SYMBOLS`: object counts, missing/new/contained objects, small scattered
  blobs, displacement, height and aspect change of the most-moved tracked object, largest-object
  height change, motion energy.
* **Gripper** (``proprio``): openness and force at the step time, their change since the previous
  step, and the peak force in between (5 values).
* **Audio** (``audio``), over the interval since the previous step: mean and peak log RMS energy,
  peak onset strength and the means of the first ``audio_mfcc`` MFCC coefficients (the run's
  ``audio_rate``, ``n_fft`` and ``hop_length``).
* **Classifier.** The fused vectors, standardised with the training steps' mean and deviation,
  feed a one-layer LSTM (``hidden`` units); its last hidden state goes through dropout and a dense
  layer to the class logits (softmax at predict time). Cross-entropy weighted by inverse class
  frequency (the paper's "adaptive weighting"), Adam at ``lr``, ``epochs`` passes in shuffled
  mini-batches, on one CPU thread (see ``baselines.small_nets.single_thread``). Seeded by ``ctx.seed``; on CPU the
  same seed gives the same probabilities.

``modalities`` masks streams for ablations (and for datasets without a gripper stream).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_sequence

from baselines.scene import SceneConfig, symbol_sequence
from baselines.small_nets import inverse_frequency_weights, single_thread
from clue_ai.data import Episode
from clue_ai.methods import Method, MethodContext
from clue_ai.methods.state import load_module_state, module_state
from clue_ai.preprocess import PreprocessConfig, frame_image, resample_audio, sample_frame_indices

Modality = Literal["frames", "audio", "proprio"]


def step_times(end_time: float, sample_hz: float, max_steps: int) -> np.ndarray:
    """The time steps: ``k / sample_hz`` up to ``end_time``, then ``end_time``; at most ``max_steps``."""
    grid = np.append(np.arange(0.0, end_time, 1.0 / sample_hz), end_time)
    return grid[sample_frame_indices(grid, end_time, sample_hz, max_steps, include_end_frame=True)]


def step_images(episode: Episode, times: np.ndarray, size: int, config: PreprocessConfig) -> np.ndarray:
    """The latest frame at or before each step, cropped like every method's, at ``size``²."""
    indices = np.clip(np.searchsorted(episode.frame_times, times, side="right") - 1, 0, None)
    return np.stack([frame_image(episode, index, config, size) for index in indices.tolist()])


def gripper_steps(times: np.ndarray, proprio_times: np.ndarray, proprio: np.ndarray) -> np.ndarray:
    """``[T, 5]``: openness, force, their change since the previous step, peak force since then."""
    now = np.stack([np.interp(times, proprio_times, proprio[:, c]) for c in range(2)], axis=1)
    change = np.diff(now, axis=0, prepend=now[:1])
    starts = np.concatenate([[-np.inf], times[:-1]])
    peaks = []
    for start, stop, force in zip(starts, times, now[:, 1], strict=True):
        inside = (proprio_times > start) & (proprio_times <= stop)
        peaks.append(max(float(proprio[inside, 1].max()), force) if inside.any() else force)
    return np.concatenate([now, change, np.array(peaks)[:, None]], axis=1)


def audio_steps(episode: Episode, times: np.ndarray, config: PreprocessConfig, n_mfcc: int) -> np.ndarray:
    """``[T, 3 + n_mfcc]``: mean/peak log RMS, peak onset strength, MFCC means over each step's interval."""
    import librosa  # slow first import (numba); only audio users pay it

    rate, hop = config.audio_rate, config.hop_length
    waveform = resample_audio(episode, rate)
    waveform = waveform[: max(round(float(times[-1]) * rate), config.n_fft)]  # nothing after the last step
    rms = np.log(librosa.feature.rms(y=waveform, frame_length=config.n_fft, hop_length=hop)[0] + 1e-6)
    onset = librosa.onset.onset_strength(y=waveform, sr=rate, hop_length=hop, n_fft=config.n_fft)
    mfcc = librosa.feature.mfcc(y=waveform, sr=rate, n_mfcc=n_mfcc, n_fft=config.n_fft, hop_length=hop)
    n = min(len(rms), len(onset), mfcc.shape[1])
    frame_times = librosa.frames_to_time(np.arange(n), sr=rate, hop_length=hop)
    starts = np.concatenate([[-np.inf], times[:-1]])
    rows = []
    for start, stop in zip(starts, times, strict=True):
        inside = np.flatnonzero((frame_times > start) & (frame_times <= stop))
        if not len(inside):  # an interval shorter than a hop: the nearest audio frame
            inside = np.array([int(np.argmin(np.abs(frame_times - stop)))])
        rows.append([rms[inside].mean(), rms[inside].max(), onset[inside].max(), *mfcc[:, inside].mean(axis=1)])
    return np.asarray(rows)


class _Net(nn.Module):
    """LSTM over the fused steps → dropout → dense → class logits."""

    def __init__(self, n_inputs: int, hidden: int, n_classes: int, dropout: float):
        super().__init__()
        self.lstm = nn.LSTM(n_inputs, hidden, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Linear(hidden, n_classes)

    def forward(self, steps: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        packed = pack_padded_sequence(steps, lengths.cpu(), batch_first=True, enforce_sorted=False)
        _, (hidden, _) = self.lstm(packed)
        return self.head(self.dropout(hidden[-1]))


def _batch(sequences: Sequence[np.ndarray], device: str) -> tuple[torch.Tensor, torch.Tensor]:
    padded = pad_sequence([torch.from_numpy(s) for s in sequences], batch_first=True)
    return padded.to(device), torch.tensor([len(s) for s in sequences])


class VioletLSTM(Method):
    """Scene symbols, gripper and audio features fused per time step and classified by an LSTM.

    The authors' earlier symbol-based early-fusion method (Violet-LSTM, Altan et al. 2021). See the
    module documentation for the symbol vocabulary and every choice.
    """

    name = "violet-lstm"

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")

        modalities: list[Modality] = Field(
            default_factory=lambda: ["frames", "audio", "proprio"], min_length=1, description="streams fused per step"
        )
        sample_hz: float = Field(1.0, gt=0, description="time steps per second (denser than CLUE-AI's 0.125 Hz)")
        max_steps: int = Field(32, ge=1, description="cap on time steps (evenly spaced, first and last kept)")
        parse_size: int = Field(128, ge=16, description="side in pixels of the image the scene parser reads")
        table_threshold: float = Field(30.0, gt=0, description="Lab distance from the table colour that is an object")
        audio_mfcc: int = Field(6, ge=1, description="MFCC coefficients averaged per step")
        hidden: int = Field(64, ge=1, description="LSTM hidden units")
        dropout: float = Field(0.2, ge=0, lt=1, description="dropout before the dense layer")
        epochs: int = Field(100, ge=1, description="training passes over the training set")
        lr: float = Field(3e-3, gt=0, description="Adam learning rate")
        batch_size: int = Field(16, ge=1, description="episodes per mini-batch")

    def __init__(self, params: BaseModel | Mapping[str, Any] | None = None, **overrides: Any):
        super().__init__(params, **overrides)
        self._net: _Net | None = None
        self._mean: np.ndarray | None = None
        self._scale: np.ndarray | None = None

    @property
    def epochs(self) -> int:
        return self.params.epochs

    @classmethod
    def search_space(cls, trial: Any) -> dict[str, Any]:
        return {
            "hidden": trial.suggest_categorical("hidden", [32, 64, 128]),
            "lr": trial.suggest_float("lr", 3e-4, 1e-2, log=True),
            "epochs": trial.suggest_int("epochs", 40, 200, step=20),
            "dropout": trial.suggest_float("dropout", 0.0, 0.5),
        }

    def step_features(self, episode: Episode, ctx: MethodContext) -> np.ndarray:
        """The fused ``[T, F]`` feature sequence of one episode (unstandardised)."""
        p = self.params
        episode.require(p.modalities)
        times = step_times(episode.end_time, p.sample_hz, p.max_steps)
        blocks = []
        if "frames" in p.modalities:
            images = step_images(episode, times, p.parse_size, ctx.preprocess)
            blocks.append(symbol_sequence(images, SceneConfig(table_threshold=p.table_threshold)))
        if "proprio" in p.modalities:
            blocks.append(gripper_steps(times, episode.proprio_times, episode.proprio))
        if "audio" in p.modalities:
            blocks.append(audio_steps(episode, times, ctx.preprocess, p.audio_mfcc))
        return np.concatenate(blocks, axis=1).astype(np.float32)

    def _sequences(self, episodes: Sequence[Episode], ctx: MethodContext) -> list[np.ndarray]:
        out = []
        with ctx.progress(f"{self.name}: scene symbols and features", len(episodes)) as advance:
            for episode in episodes:
                out.append(self.step_features(episode, ctx))
                advance()
        return out

    def _standardise(self, sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [((s - self._mean) / self._scale).astype(np.float32) for s in sequences]

    def _fit(self, train: list[Episode], ctx: MethodContext) -> None:
        p = self.params
        raw = self._sequences(train, ctx)
        steps = np.concatenate(raw)
        self._mean = steps.mean(axis=0)
        std = steps.std(axis=0)
        self._scale = np.where(std > 1e-6, std, 1.0)
        sequences = self._standardise(raw)
        labels = torch.tensor([ctx.classes.index(e.label) for e in train])
        weights = inverse_frequency_weights(labels, len(ctx.classes))
        with torch.random.fork_rng(devices=[]), single_thread():
            torch.manual_seed(ctx.seed)
            net = _Net(steps.shape[1], p.hidden, len(ctx.classes), p.dropout).to(ctx.device)
            order = torch.Generator().manual_seed(ctx.seed)
            optimiser = torch.optim.Adam(net.parameters(), lr=p.lr)
            loss_fn = nn.CrossEntropyLoss(weight=weights.to(ctx.device))
            net.train()
            with ctx.progress(f"{self.name}: training", p.epochs) as advance:
                for _ in range(p.epochs):
                    for batch in torch.randperm(len(train), generator=order).split(p.batch_size):
                        x, lengths = _batch([sequences[i] for i in batch], ctx.device)
                        loss = loss_fn(net(x, lengths), labels[batch].to(ctx.device))
                        optimiser.zero_grad()
                        loss.backward()
                        optimiser.step()
                    advance()
        ctx.logger.info("%s: trained on %d episodes, %d features per step", self.name, len(train), steps.shape[1])
        self._net = net.eval()

    def _state(self) -> dict[str, Any]:
        """The network's arrays and the standardisation of the steps."""
        return {"network": module_state(self._net), "mean": self._mean, "scale": self._scale}

    def _from_state(self, state: dict[str, Any]) -> None:
        self._mean, self._scale = state["mean"], state["scale"]
        net = _Net(len(self._mean), self.params.hidden, len(self.classes_), self.params.dropout)
        self._net = load_module_state(net, state["network"], f"{self.name} network").eval()

    def _predict_proba(self, episodes: list[Episode], ctx: MethodContext) -> np.ndarray:
        sequences = self._standardise(self._sequences(episodes, ctx))
        with torch.no_grad(), single_thread():
            x, lengths = _batch(sequences, ctx.device)
            proba = torch.softmax(self._net.to(ctx.device)(x, lengths), dim=1).cpu().numpy().astype(np.float64)
        return proba / proba.sum(axis=1, keepdims=True)
