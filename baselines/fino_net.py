"""FINO-Net: RGB-D frames through convolutional LSTMs, fused late with an audio CNN (Inceoglu et al. 2021).

FINO-Net (Inceoglu, Aksoy, Ak, Sariel, IROS 2021, arXiv 2011.05817; public code
github.com/ardai/fino-net, notebook ``src/finonet-rgb-d-a.ipynb``) detects manipulation failures from
a head camera's RGB and depth frames and the microphone. It learns whatever ``ctx.classes`` are: the
paper's success/failure labels or the suite's seven classes. What the paper and their code give,
and what is ours (marked *ours*):

* **Frames.** 8 per episode: ``frames_per_third`` (4) from the first third and 4 from the last third
  of the frames in which the arm is in view (their ``n_sample_frames: 8``, ``np.split`` into thirds).
  Their code finds those frames by thresholding each depth image's mean at 500 mm; a fixed
  threshold depends on their camera's height, so *ours* is relative: a frame's mean valid depth
  (0 = no reading is left out) below the 90th percentile of the episode's frames by more than
  ``arm_drop_mm`` (5 mm) — the arm is closer to the camera than the table it covers. Fewer than
  ``min_arm_frames`` (4) such frames, or no depth used, and the thirds are of all frames (*ours*).
  Their code draws the 4 of each third at random on every read; *ours* are evenly spaced (first
  and last of each third kept, repeats where a third has fewer than 4), so each episode's frames
  are decoded once per fit or predict. *Ours*, like every method of the suite: only frames recorded
  up to the identification time (``Episode.end_time``) are candidates.
* **Image.** Cropped like every method's (``ctx.preprocess.crop_box`` or the centred square; their
  code crops a fixed 224×224 window of the 640×480 image) and scaled to ``image_size`` (their
  224), RGB in 0..1 without mean/std normalisation (their ``normalize: False``). Depth (when used)
  is divided by the frame's largest reading as in their code, 0 staying "no reading", and stacked
  as a fourth channel. The pipeline's test-time pixel dropout reaches the RGB channels.
* **Depth** (``depth``): ``on`` needs depth in every episode (a ``DataError`` naming those without);
  ``off`` reads RGB only (3 channels); ``auto`` (*ours*, default) uses depth when every training
  episode has it. What fit resolved is kept in the fitted state (:attr:`FINONet.uses_depth`) and
  used at predict time: a model trained with depth refuses an episode without it, naming it.
  (It is not in ``provenance``, which records pretrained parts; FINO-Net has none.)
* **Visual branch** (their ``FinoNetRGBD``): three blocks, each two 3×3 convolutions without padding
  with batch norm and ReLU, 2×2 max pooling, dropout, then a convolutional LSTM over the 8 frames
  (3×3 gates from one convolution over ``[x, h]``) and dropout; ``channels`` (64, 128, 128). The
  last frame's hidden state of the third LSTM, flattened, is the visual embedding. Their code
  also applies dropout after the first convolution of blocks 2 and 3, and (``F.dropout`` without
  ``training``) at test time too; *ours*: dropout after pooling and after each LSTM, in training only.
* **Audio branch** (their ``AudioCNN``): the suite's MFCC matrix of the audio window ending at the
  identification time (``ctx.preprocess``: ``window_s``, ``n_mfcc``…, through the feature store
  when there is one; their code takes librosa's default 20 coefficients of the whole recording,
  padded to 3500 frames), standardised per coefficient with the training episodes' mean and
  deviation (*ours*), as a ``[time, n_mfcc]`` image → convolution over ``audio_kernel`` (32) time
  frames × all coefficients with ``audio_filters`` (64) filters → ReLU → a ``audio_kernel`` × 1
  convolution → ReLU → max over time.
* **Fusion** (late, their ``FinonetRGBDA``): the two embeddings concatenated → dense (``dense``,
  1024) → ReLU → dropout → dense → class logits. ``modalities`` masks a branch for ablations.
* **Training.** End to end from random weights (their fused model starts from a separately
  trained RGB-D branch; *ours* trains both at once). Adam at ``lr`` (1e-6) for ``epochs`` (1000)
  in shuffled mini-batches of ``batch_size`` (16) episodes, cross-entropy (``class_weight``: their
  ``none``, or ``balanced`` by inverse class frequency), dropout ``dropout`` (0.4). Augmentation
  in training only, drawn per episode and epoch from a generator seeded by ``ctx.seed``: colour
  jitter (brightness, contrast, saturation factors in ``1 ± jitter``, hue shift in ``± jitter``,
  their 0.2, one draw for all 8 frames, applied in that fixed order; their code applies it to the
  depth image too, *ours* to RGB only) and a horizontal flip with probability ½ (``flip``) of
  all frames and depth. One CPU thread (see ``baselines.small_nets.single_thread``); the same
  seed gives the same probabilities. Their lr 1e-6 for 1000 epochs does not fit a CPU: the
  benchmark's quick profile sets a small network and few epochs (``benchmark/profiles.yaml``).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn
from torch.nn import functional as F

from baselines.small_nets import inverse_frequency_weights, single_thread
from clue_ai.data import Episode
from clue_ai.errors import ConfigError, DataError, Problem
from clue_ai.methods import Method, MethodContext
from clue_ai.methods.state import load_module_state, module_state
from clue_ai.preprocess import PreprocessConfig, crop_and_resize, frame_image, mfcc_features

Modality = Literal["frames", "audio"]
REFERENCE_PERCENTILE = 90  # the episode's "arm out of view" mean depth: most frames nearer than it are the arm


def arm_in_view(depth: np.ndarray, drop_mm: float) -> np.ndarray:
    """Boolean ``[T]``: frames whose mean valid depth (0 = no reading, left out) lies more than ``drop_mm``
    below the 90th percentile of the frames' means — the arm nearer to the camera than the scene it covers.
    A frame without any reading is not counted."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = depth > 0
    counts = valid.sum(axis=(1, 2))
    means = np.where(counts > 0, depth.sum(axis=(1, 2)) / np.maximum(counts, 1), np.nan)
    if np.isnan(means).all():
        return np.zeros(len(depth), dtype=bool)
    reference = np.nanpercentile(means, REFERENCE_PERCENTILE)
    return np.nan_to_num(means, nan=np.inf) < reference - drop_mm


def select_frames(in_view: np.ndarray | None, n_frames: int, per_third: int = 4, min_view: int = 4) -> np.ndarray:
    """FINO-Net's frames: ``per_third`` evenly spaced indices from the first and from the last third of the
    frames with the arm in view (``in_view``), or of all ``n_frames`` when ``in_view`` is None or holds fewer
    than ``min_view``; ``2 * per_third`` indices, ascending, repeated where a third is short."""
    pool = np.flatnonzero(in_view) if in_view is not None else np.array([], dtype=np.int64)
    if len(pool) < max(min_view, 1):
        pool = np.arange(n_frames)
    third = len(pool) // 3
    first, last = pool[: max(third, 1)], pool[2 * third :]
    pick = [seg[np.round(np.linspace(0, len(seg) - 1, per_third)).astype(int)] for seg in (first, last)]
    return np.concatenate(pick).astype(np.int64)


def depth_image(depth: np.ndarray, config: PreprocessConfig, size: int) -> np.ndarray:
    """One depth frame cropped like the RGB one, divided by its largest reading (their code), float32 0..1."""
    scaled = crop_and_resize(np.asarray(depth, dtype=np.float32), config.crop_box, size)
    peak = float(scaled.max())
    return scaled / peak if peak > 0 else scaled


class ConvLSTMCell(nn.Module):
    """A convolutional LSTM cell: the four gates from one 3×3 convolution over ``[x, h]``."""

    def __init__(self, in_channels: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(in_channels + hidden, 4 * hidden, kernel_size=3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, T, C, H, W]`` → the hidden states ``[B, T, hidden, H, W]``."""
        b, _, _, height, width = x.shape
        h = c = x.new_zeros(b, self.hidden, height, width)
        out = []
        for step in x.unbind(1):
            i, f, o, g = self.gates(torch.cat([step, h], dim=1)).chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            out.append(h)
        return torch.stack(out, dim=1)


def _block(in_channels: int, channels: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for k in range(2):
        layers += [nn.Conv2d(in_channels if k == 0 else channels, channels, 3), nn.BatchNorm2d(channels), nn.ReLU()]
    return nn.Sequential(*layers, nn.MaxPool2d(2))


def visual_side(image_size: int) -> int:
    """Side of the third block's maps: each block loses 4 pixels to its convolutions, then halves."""
    side = image_size
    for _ in range(3):
        side = (side - 4) // 2
    return side


class AudioCNN(nn.Sequential):
    """Their ``AudioCNN``: MFCCs ``[B, time, n_mfcc]`` → a convolution over ``kernel`` frames × every coefficient →
    ReLU → a ``kernel`` × 1 convolution → ReLU → max over time → ``[B, filters]``.

    Both kernels span the whole coefficient axis, so both are 1-D convolutions over time, and they run as such:
    ``conv1d`` on the ``Conv2d`` weights of their code (kept, so the state's keys and shapes are theirs) gives
    the same forward pass and took 31 against 102 ms forward and backward at the standard profile's shapes
    (8 episodes of 751 × 40, 32 filters; one thread), where ``conv2d`` spent 62 ms on a 32 × 40 kernel's backward.
    """

    def __init__(self, n_mfcc: int, filters: int, kernel: int):
        super().__init__(
            nn.Conv2d(1, filters, (kernel, n_mfcc)), nn.ReLU(), nn.Conv2d(filters, filters, (kernel, 1)), nn.ReLU()
        )

    def forward(self, mfcc: torch.Tensor) -> torch.Tensor:
        first, relu, second, _ = self
        x = relu(F.conv1d(mfcc.transpose(1, 2), first.weight.squeeze(1).transpose(1, 2), first.bias))  # [B, filters, t]
        x = relu(F.conv1d(x, second.weight.squeeze(3), second.bias))
        return F.adaptive_max_pool1d(x, 1).flatten(1)


class _Net(nn.Module):
    """Visual branch (conv blocks + ConvLSTMs) and audio CNN, concatenated → dense → class logits."""

    def __init__(self, p: Any, in_channels: int, n_mfcc: int, n_classes: int):
        super().__init__()
        self.dropout = nn.Dropout(p.dropout)
        width = 0
        self.blocks = self.lstms = None
        if "frames" in p.modalities:
            sizes = [in_channels, *p.channels]
            self.blocks = nn.ModuleList(_block(a, b) for a, b in itertools.pairwise(sizes))
            self.lstms = nn.ModuleList(ConvLSTMCell(c, c) for c in p.channels)
            width += p.channels[-1] * visual_side(p.image_size) ** 2
        self.audio = AudioCNN(n_mfcc, p.audio_filters, p.audio_kernel) if "audio" in p.modalities else None
        if self.audio is not None:
            width += p.audio_filters
        self.head = nn.Sequential(
            nn.Linear(width, p.dense), nn.ReLU(), nn.Dropout(p.dropout), nn.Linear(p.dense, n_classes)
        )

    def forward(self, frames: torch.Tensor | None, mfcc: torch.Tensor | None) -> torch.Tensor:
        parts = []
        if self.blocks is not None:
            x = frames  # [B, T, C, S, S]
            for block, lstm in zip(self.blocks, self.lstms, strict=True):
                b, t = x.shape[:2]
                x = self.dropout(block(x.flatten(0, 1)))
                x = self.dropout(lstm(x.unflatten(0, (b, t))))
            parts.append(x[:, -1].flatten(1))
        if self.audio is not None:
            parts.append(self.audio(mfcc))
        return self.head(torch.cat(parts, dim=1))


class FINONet(Method):
    """FINO-Net: 8 RGB(-D) frames through three conv + ConvLSTM blocks, fused late with an MFCC CNN.

    Inceoglu et al., IROS 2021. See the module documentation for what follows their code and what is ours.
    """

    name = "fino-net"

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")

        modalities: list[Modality] = Field(
            default_factory=lambda: ["frames", "audio"], min_length=1, description="branches fused (frames = RGB-D)"
        )
        depth: Literal["auto", "on", "off"] = Field(
            "auto", description="depth as a 4th channel: on, off, or auto (when every training episode has it)"
        )
        image_size: int = Field(224, ge=36, description="side of the square input image (their code: 224)")
        frames_per_third: int = Field(4, ge=1, description="frames from the first and from the last third (paper 4)")
        arm_drop_mm: float = Field(
            5.0, ge=0, description="a frame's mean depth this far below the episode's 90th percentile: arm in view"
        )
        min_arm_frames: int = Field(4, ge=1, description="fewer arm-in-view frames than this: sample all frames")
        channels: tuple[int, int, int] = Field((64, 128, 128), description="channels of the three conv+ConvLSTM blocks")
        audio_filters: int = Field(64, ge=1, description="filters of the audio CNN")
        audio_kernel: int = Field(32, ge=1, description="MFCC frames each audio convolution spans")
        dense: int = Field(1024, ge=1, description="units of the fusion's hidden dense layer")
        dropout: float = Field(0.4, ge=0, lt=1, description="dropout probability (paper 0.4)")
        jitter: float = Field(0.2, ge=0, lt=0.5, description="colour jitter strength in training (their 0.2); 0 = none")
        flip: bool = Field(True, description="random horizontal flips in training")
        class_weight: Literal["none", "balanced"] = Field(
            "none", description="cross-entropy class weights: none (their code) or inverse class frequency"
        )
        epochs: int = Field(1000, ge=1, description="training passes (their code: 1000)")
        lr: float = Field(1e-6, gt=0, description="Adam learning rate (their code: 1e-6)")
        batch_size: int = Field(16, ge=1, description="episodes per mini-batch (their code: 16)")

    def __init__(self, params: BaseModel | Mapping[str, Any] | None = None, **overrides: Any):
        super().__init__(params, **overrides)
        self._net: _Net | None = None
        self._depth: bool | None = None
        self._mfcc_mean: np.ndarray | None = None
        self._mfcc_scale: np.ndarray | None = None

    @property
    def epochs(self) -> int:
        return self.params.epochs

    @property
    def uses_depth(self) -> bool | None:
        """Whether the fitted model reads depth as a fourth channel (None before fitting)."""
        return self._depth

    @classmethod
    def search_space(cls, trial: Any) -> dict[str, Any]:
        return {
            "lr": trial.suggest_float("lr", 1e-4, 3e-3, log=True),
            "epochs": trial.suggest_int("epochs", 10, 60, step=10),
            "dropout": trial.suggest_float("dropout", 0.0, 0.5),
        }

    # -- inputs ---------------------------------------------------------------------------------

    def _resolve_depth(self, train: Sequence[Episode]) -> bool:
        if "frames" not in self.params.modalities or self.params.depth == "off":
            return False
        if self.params.depth == "auto":
            return all(e.depth is not None for e in train)
        self._require_depth(train, "depth=on")
        return True

    def _require_depth(self, episodes: Sequence[Episode], why: str) -> None:
        lacking = [e.id for e in episodes if e.depth is None]
        if lacking:
            message = f"{self.name} reads depth ({why}), which the episode lacks"
            raise DataError([Problem(message, episode) for episode in lacking])

    def frame_indices(self, episode: Episode) -> np.ndarray:
        """The indices into ``episode``'s frames of the ``2 * frames_per_third`` frames this model reads."""
        p = self.params
        usable = max(1, int(np.searchsorted(episode.frame_times, episode.end_time, side="right")))
        in_view = arm_in_view(episode.depth[:usable], p.arm_drop_mm) if self._depth else None
        return select_frames(in_view, usable, p.frames_per_third, p.min_arm_frames)

    def episode_frames(self, episode: Episode, config: PreprocessConfig) -> np.ndarray:
        """float32 ``[2 * frames_per_third, 3 or 4, S, S]``: RGB in 0..1 (and depth over its frame's maximum)."""
        size = self.params.image_size
        out = []
        for index in self.frame_indices(episode).tolist():
            channels = list(frame_image(episode, index, config, size).astype(np.float32).transpose(2, 0, 1) / 255.0)
            if self._depth:
                channels.append(depth_image(episode.depth[index], config, size))
            out.append(np.stack(channels))
        return np.stack(out).astype(np.float32)

    def _inputs(
        self, episodes: Sequence[Episode], ctx: MethodContext, fit: bool = False
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Every episode's frames ``[N, T, C, S, S]`` and standardised MFCCs ``[N, time, n_mfcc]``, decoded once
        (``fit``: the MFCC standardisation is taken from these episodes)."""
        frames = mfcc = None
        if "frames" in self.params.modalities:
            if self._depth:
                self._require_depth(episodes, "the model was trained with depth")
            stacks = []
            with ctx.progress(f"{self.name}: reading frames", len(episodes)) as advance:
                for episode in episodes:
                    stacks.append(self.episode_frames(episode, ctx.preprocess))
                    advance()
            frames = torch.from_numpy(np.stack(stacks))
        if "audio" in self.params.modalities:
            if ctx.features is not None:
                raw = ctx.features.mfcc(episodes, ctx.preprocess)
            else:
                raw = [mfcc_features(e, ctx.preprocess) for e in episodes]
            stacked = np.stack(raw).transpose(0, 2, 1)  # [N, time, n_mfcc]
            if fit:
                self._mfcc_mean = stacked.mean(axis=(0, 1))
                std = stacked.std(axis=(0, 1))
                self._mfcc_scale = np.where(std > 1e-6, std, 1.0)
            mfcc = torch.from_numpy(((stacked - self._mfcc_mean) / self._mfcc_scale).astype(np.float32))
        return frames, mfcc

    def _augment(self, frames: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Colour jitter (RGB) and a horizontal flip (all channels), one draw per episode of the batch."""
        import torchvision.transforms.functional as tvf  # here: torchvision pulls in torch._dynamo (~2 s)

        p, out = self.params, []
        for clip in frames:  # [T, C, S, S]
            draws = torch.rand(5, generator=generator).tolist()
            rgb, rest = clip[:, :3], clip[:, 3:]
            if p.jitter > 0:
                spread = lambda u: 1.0 + p.jitter * (2 * u - 1)  # noqa: E731
                rgb = tvf.adjust_brightness(rgb, spread(draws[0]))
                rgb = tvf.adjust_contrast(rgb, spread(draws[1]))
                rgb = tvf.adjust_saturation(rgb, spread(draws[2]))
                rgb = tvf.adjust_hue(rgb, p.jitter * (2 * draws[3] - 1))
            clip = torch.cat([rgb, rest], dim=1)
            out.append(clip.flip(-1) if p.flip and draws[4] < 0.5 else clip)
        return torch.stack(out)

    # -- fit / predict --------------------------------------------------------------------------

    def _fit(self, train: list[Episode], ctx: MethodContext) -> None:
        p = self.params
        self._depth = self._resolve_depth(train)
        frames, mfcc = self._inputs(train, ctx, fit=True)
        labels = torch.tensor([ctx.classes.index(e.label) for e in train])
        weights = inverse_frequency_weights(labels, len(ctx.classes)) if p.class_weight == "balanced" else None
        n_mfcc = mfcc.shape[2] if mfcc is not None else 0
        if mfcc is not None and mfcc.shape[1] < p.audio_kernel * 2 - 1:
            raise ConfigError(
                f"{self.name}: the audio window gives {mfcc.shape[1]} MFCC frames, too few for two convolutions over "
                f"audio_kernel={p.audio_kernel} frames; lower audio_kernel or raise preprocess.window_s"
            )
        with torch.random.fork_rng(devices=[]), single_thread():
            torch.manual_seed(ctx.seed)
            net = _Net(p, 4 if self._depth else 3, n_mfcc, len(ctx.classes)).to(ctx.device)
            order = torch.Generator().manual_seed(ctx.seed)
            augment = torch.Generator().manual_seed(ctx.seed + 1)
            optimiser = torch.optim.Adam(net.parameters(), lr=p.lr)
            loss_fn = nn.CrossEntropyLoss(weight=None if weights is None else weights.to(ctx.device))
            net.train()
            with ctx.progress(f"{self.name}: training", p.epochs) as advance:
                for _ in range(p.epochs):
                    for batch in torch.randperm(len(train), generator=order).split(p.batch_size):
                        x = self._augment(frames[batch], augment).to(ctx.device) if frames is not None else None
                        a = mfcc[batch].to(ctx.device) if mfcc is not None else None
                        loss = loss_fn(net(x, a), labels[batch].to(ctx.device))
                        optimiser.zero_grad()
                        loss.backward()
                        optimiser.step()
                    advance()
        ctx.logger.info(
            "%s: trained on %d episodes, %s frames", self.name, len(train), "RGB-D" if self._depth else "RGB"
        )
        self._net = net.eval()

    def _state(self) -> dict[str, Any]:
        """The network's arrays, whether it reads depth, the MFCC standardisation and its width."""
        return {
            "network": module_state(self._net),
            "depth": bool(self._depth),
            "mfcc_mean": self._mfcc_mean,
            "mfcc_scale": self._mfcc_scale,
        }

    def _from_state(self, state: dict[str, Any]) -> None:
        self._depth = bool(state["depth"])
        self._mfcc_mean, self._mfcc_scale = state["mfcc_mean"], state["mfcc_scale"]
        n_mfcc = len(self._mfcc_mean) if self._mfcc_mean is not None else 0
        net = _Net(self.params, 4 if self._depth else 3, n_mfcc, len(self.classes_))
        self._net = load_module_state(net, state["network"], f"{self.name} network").eval()

    def _predict_proba(self, episodes: list[Episode], ctx: MethodContext) -> np.ndarray:
        frames, mfcc = self._inputs(episodes, ctx)
        net, size = self._net.to(ctx.device), self.params.batch_size
        out = []
        with torch.no_grad(), single_thread():
            for start in range(0, len(episodes), size):
                x = frames[start : start + size].to(ctx.device) if frames is not None else None
                a = mfcc[start : start + size].to(ctx.device) if mfcc is not None else None
                out.append(torch.softmax(net(x, a), dim=1).cpu().numpy().astype(np.float64))
        proba = np.concatenate(out)
        return proba / proba.sum(axis=1, keepdims=True)
