"""The CLUE-AI network (paper, section 3): visual, auditory and proprioceptive stages and late fusion.

Where the paper is vague, this module decides (docs/model.md lists the same choices):

* **Visual stage.** The per-frame backbone features — as extracted (the paper), or with
  ``frame_reference="first"`` as their change since the episode's first sampled frame — are
  standardised per feature with the
  training frames' statistics (mean, and the std floored at 10 % of the mean std over features,
  so that a feature nearly constant in training cannot explode at test time), then dropout
  (0.4) and a one-layer LSTM (or plain
  ``tanh`` RNN) with ``hidden`` units over the real frames (padding never enters the recurrence;
  :class:`Recurrent` is ``nn.LSTM`` with its input projection batched over all frames), then
  scaled dot-product self-attention over its outputs ``H`` (``T×hidden``, queries = keys = values
  = ``H``, no projections, scale ``1/sqrt(hidden)``, padded frames masked as keys). Each real
  query's attention row sums to 1; a frame's **attention weight** is the mean of its column over
  the real queries, so the weights sum to 1 over the real frames and are 0 for padding. Averaging
  the per-query attention outputs equals ``Σ_t a_t h_t``; that vector goes through the dense layer
  (``hidden → hidden``, tanh) and is concatenated with the recurrent output (the last real step's
  hidden state): ``r^v ∈ R^{2·hidden}`` = 1024 at the paper's hidden 512. Without attention
  (ablation) ``r^v`` is the recurrent output alone, ``R^{hidden}``.
* **Auditory stage.** The MFCC matrix is read as a one-channel ``[time, coefficients]`` image (the
  paper: "2D data ([time, features])"), standardised per coefficient with training statistics.
  Four convolutions (16, 32, 32, 64 channels) with ReLU, each with stride 2 on both axes and
  "same" padding; ``square`` kernels are 3×3, ``rectangular`` ones alternate (16, 4) and (16, 5)
  (time × coefficients) with the same strides — the paper's "strides of the same size" read as
  "the same strides as the square setting". Then 2×2 max-pooling, flatten, dense + ReLU →
  ``r^a ∈ R^64``.
* **Proprioceptive stage.** Openness and force (standardised per channel with training
  statistics) as a 2-channel sequence: two 1-D convolutions (16, 32 channels, kernel 5, ReLU),
  max-pooling by 2, flatten, dense + ReLU, dropout → ``r^p ∈ R^64``.
* **Late fusion.** Concatenation (1152 with all three at hidden 512), dense (``fusion_hidden``,
  ReLU), dropout 0.4, dense to the classes; softmax is applied outside (the loss takes logits).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal, get_args

import torch
from torch import nn

AUDIO_WIDTH = 64
PROPRIO_WIDTH = 64
AUDIO_CHANNELS = (16, 32, 32, 64)
FrameReference = Literal["none", "first"]  # what the visual stage's features are taken relative to
FRAME_REFERENCES: tuple[str, ...] = get_args(FrameReference)
AUDIO_KERNELS = {"square": [(3, 3)] * 4, "rectangular": [(16, 4), (16, 5), (16, 4), (16, 5)]}


class Recurrent(nn.Module):
    """A one-layer LSTM (gates i, f, g, o as ``nn.LSTM``) or tanh RNN over padded sequences.

    Same parameters, initialisation and results as ``nn.LSTM``/``nn.RNN`` on packed sequences, but
    the input projection ``x W_ih^T`` runs as **one** GEMM over all real frames of the batch rather
    than one small GEMM per time step: with 25 088-wide VGG16 features that matrix is 200 MB, and
    reading it once per step made CPU training memory-bound (docs/model.md, Performance).
    ``projection="bf16"`` runs that GEMM under bf16 autocast (the fp32 weights are cast each step, the
    gradient comes back in fp32, Adam keeps fp32 state); the recurrence stays fp32.
    """

    def __init__(self, input_size: int, hidden_size: int, cell: str, projection: str = "fp32"):
        super().__init__()
        self.cell = cell
        self.projection = projection
        self.hidden_size = hidden_size
        gates = 4 if cell == "lstm" else 1
        self.weight_ih = nn.Parameter(torch.empty(gates * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(gates * hidden_size, hidden_size))
        self.bias_ih = nn.Parameter(torch.empty(gates * hidden_size))
        self.bias_hh = nn.Parameter(torch.empty(gates * hidden_size))
        bound = 1.0 / math.sqrt(hidden_size)
        for weight in self.parameters():
            nn.init.uniform_(weight, -bound, bound)

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` ``[B, T, D]`` → outputs ``[B, T, hidden]`` (0 at padding) and each sequence's last state."""
        batch, steps, _ = x.shape
        real = torch.arange(steps, device=x.device)[None, :] < lengths.to(x.device)[:, None]
        projected = x.new_zeros(batch, steps, self.weight_ih.shape[0])
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.projection == "bf16"):
            values = nn.functional.linear(x[real], self.weight_ih, self.bias_ih + self.bias_hh)
        projected[real] = values.to(projected.dtype)
        h = x.new_zeros(batch, self.hidden_size)
        c = x.new_zeros(batch, self.hidden_size)
        outputs = []
        for t in range(steps):
            gates = projected[:, t] + h @ self.weight_hh.T
            if self.cell == "lstm":
                i, f, g, o = gates.chunk(4, dim=1)
                c_new = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
                h_new = torch.sigmoid(o) * torch.tanh(c_new)
                c = torch.where(real[:, t, None], c_new, c)
            else:
                h_new = torch.tanh(gates)
            h = torch.where(real[:, t, None], h_new, h)  # a finished sequence keeps its last state
            outputs.append(h_new * real[:, t, None])
        return torch.stack(outputs, dim=1), h


class FrameDropout(nn.Module):
    """Inverted dropout, as ``nn.Dropout``, with its mask drawn as ``uniform >= p``.

    On the CPU ``nn.Dropout``'s ``bernoulli_`` costs about twice a uniform draw and a compare; on the
    25 088-wide frame features it was 15 % of a VGG16-LSTM training step (reports/perf/perf.md). The
    distribution of the mask is the same; its random stream (torch's generator, seeded) differs.
    """

    def __init__(self, p: float):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0:
            return x
        return x * (torch.rand_like(x) >= self.p).to(x.dtype).mul_(1.0 / (1.0 - self.p))


class StreamDropout(nn.Module):
    """During training, each episode's stream outputs (``r^v``, ``r^a``, ``r^p``) are each zeroed with
    probability ``p``, never all of one episode's at once (ModDrop, Neverova et al., 2015).

    Why: on a small training set the late fusion fits its training episodes through whichever stream
    is easiest to memorise and stops learning from the others, so the fused model can score below its
    best single stream; with streams dropped, every stream has to predict on its own as well. Not in
    the paper (``p = 0``, the default, is the paper's model); a no-op with one stream or in eval mode.
    """

    def __init__(self, p: float):
        super().__init__()
        if not 0 <= p < 1:
            raise ValueError(f"stream dropout {p} must be in [0, 1)")
        self.p = p

    def forward(self, parts: list[torch.Tensor]) -> list[torch.Tensor]:
        if not self.training or self.p == 0 or len(parts) < 2:
            return parts
        keep = torch.rand(parts[0].shape[0], len(parts), device=parts[0].device) >= self.p
        keep[~keep.any(dim=1)] = True  # an episode that would lose every stream keeps them all
        return [part * keep[:, i : i + 1].to(part.dtype) for i, part in enumerate(parts)]


class VisualStage(nn.Module):
    """Per-frame features ``[B, T, D]`` (+ real lengths) → ``r^v`` and per-frame attention weights.

    ``reference="first"`` feeds each frame's features as their change since the episode's first
    sampled frame (the robot's first view of the scene), which takes out what is constant within
    an episode (table, lighting, layout) and leaves what happened; ``"none"`` (the paper) feeds them
    as extracted. Either way they are standardised next (:meth:`referenced` is what the statistics
    are taken of).
    """

    def __init__(
        self,
        input_dim: int,
        hidden: int,
        recurrent: str,
        attention: bool,
        dropout: float,
        projection: str = "fp32",
        reference: FrameReference = "none",
    ):
        super().__init__()
        if reference not in FRAME_REFERENCES:
            raise ValueError(f"frame reference {reference!r} is not one of {FRAME_REFERENCES}")
        self.reference = reference
        self.register_buffer("mean", torch.zeros(input_dim))
        self.register_buffer("std", torch.ones(input_dim))
        self.dropout = FrameDropout(dropout)
        self.recurrent = Recurrent(input_dim, hidden, recurrent, projection)
        self.attention = nn.Sequential(nn.Linear(hidden, hidden), nn.Tanh()) if attention else None
        self.out_dim = 2 * hidden if attention else hidden

    def referenced(self, frames: torch.Tensor) -> torch.Tensor:
        """``frames`` ``[B, T, D]`` as the recurrence sees them before standardisation."""
        return frames - frames[:, :1] if self.reference == "first" else frames

    def forward(self, frames: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        hidden, last = self.recurrent(self.dropout((self.referenced(frames) - self.mean) / self.std), lengths)
        if self.attention is None:
            return last, None
        weights = frame_attention(hidden, lengths)
        context = torch.einsum("bt,bth->bh", weights, hidden)
        return torch.cat([self.attention(context), last], dim=1), weights


def frame_attention(hidden: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Per-frame weights ``[B, T]``: scaled dot-product self-attention averaged over the real queries."""
    steps = torch.arange(hidden.shape[1], device=hidden.device)
    real = steps[None, :] < lengths.to(hidden.device)[:, None]  # [B, T]
    scores = hidden @ hidden.transpose(1, 2) / math.sqrt(hidden.shape[-1])  # [B, query, key]
    scores = scores.masked_fill(~real[:, None, :], float("-inf"))
    rows = torch.softmax(scores, dim=-1) * real[:, :, None]  # padded queries contribute nothing
    return rows.sum(dim=1) / real.sum(dim=1, keepdim=True)


class AuditoryStage(nn.Module):
    """MFCC ``[B, n_mfcc, F]`` → ``r^a`` ``[B, 64]``."""

    def __init__(self, n_mfcc: int, n_frames: int, kernels: str):
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_mfcc))
        self.register_buffer("std", torch.ones(n_mfcc))
        layers: list[nn.Module] = []
        channels = 1
        for width, kernel in zip(AUDIO_CHANNELS, AUDIO_KERNELS[kernels], strict=True):
            padding = (kernel[0] // 2, kernel[1] // 2)
            layers += [nn.Conv2d(channels, width, kernel, stride=2, padding=padding), nn.ReLU()]
            channels = width
        layers += [nn.MaxPool2d(2, ceil_mode=True), nn.Flatten(1)]
        # channels-last weights make oneDNN's convolutions ~1.7x faster here (forward + backward)
        self.conv = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 1, n_frames, n_mfcc)).shape[1]
        self.dense = nn.Sequential(nn.Linear(flat, AUDIO_WIDTH), nn.ReLU())
        self.out_dim = AUDIO_WIDTH

    def forward(self, mfcc: torch.Tensor) -> torch.Tensor:
        normalised = (mfcc - self.mean[None, :, None]) / self.std[None, :, None]
        return self.dense(self.conv(normalised.transpose(1, 2)[:, None]))  # [B, 1, time, coefficients]


class ProprioStage(nn.Module):
    """Gripper signals ``[B, 2, S]`` → ``r^p`` ``[B, 64]``."""

    def __init__(self, steps: int, dropout: float):
        super().__init__()
        self.register_buffer("mean", torch.zeros(2))
        self.register_buffer("std", torch.ones(2))
        self.conv = nn.Sequential(
            nn.Conv1d(2, 16, 5, padding=2),
            nn.ReLU(),
            nn.Conv1d(16, 32, 5, padding=2),
            nn.ReLU(),
            nn.MaxPool1d(2, ceil_mode=True),
            nn.Flatten(1),
        )
        flat = 32 * math.ceil(steps / 2)
        self.dense = nn.Sequential(nn.Linear(flat, PROPRIO_WIDTH), nn.ReLU(), nn.Dropout(dropout))
        self.out_dim = PROPRIO_WIDTH

    def forward(self, signals: torch.Tensor) -> torch.Tensor:
        return self.dense(self.conv((signals - self.mean[None, :, None]) / self.std[None, :, None]))


class ClueAINet(nn.Module):
    """The stages of the configured modalities, concatenated and classified (late fusion).

    ``dims`` gives the input sizes: ``frames`` (feature width D), ``audio`` ((n_mfcc, F)),
    ``proprio`` (S); a modality absent from ``dims`` has no stage. ``projection`` is the precision of
    the LSTM's input projection (see :class:`Recurrent`); ``frame_reference`` what the visual stage
    feeds its recurrence (see :class:`VisualStage`); ``stream_dropout`` the probability of dropping
    a stream's output in training (see :class:`StreamDropout`).
    """

    def __init__(
        self,
        dims: Mapping[str, int | tuple[int, int]],
        n_classes: int,
        hidden: int = 512,
        recurrent: str = "lstm",
        attention: bool = True,
        audio_kernels: str = "square",
        fusion_hidden: int = 256,
        dropout: float = 0.4,
        projection: str = "fp32",
        frame_reference: FrameReference = "none",
        stream_dropout: float = 0.0,
    ):
        super().__init__()
        if not dims:
            raise ValueError("ClueAINet needs at least one modality")
        frames = dims.get("frames")
        self.visual = (
            VisualStage(frames, hidden, recurrent, attention, dropout, projection, frame_reference)
            if "frames" in dims
            else None
        )
        self.auditory = AuditoryStage(*dims["audio"], audio_kernels) if "audio" in dims else None
        self.proprio = ProprioStage(dims["proprio"], dropout) if "proprio" in dims else None
        self.fused_dim = sum(s.out_dim for s in (self.visual, self.auditory, self.proprio) if s is not None)
        self.stream_dropout = StreamDropout(stream_dropout)
        layers = [nn.Linear(self.fused_dim, fusion_hidden), nn.ReLU(), nn.Dropout(dropout)]
        self.head = nn.Sequential(*layers, nn.Linear(fusion_hidden, n_classes))

    def represent(
        self,
        frames: torch.Tensor | None = None,
        lengths: torch.Tensor | None = None,
        audio: torch.Tensor | None = None,
        proprio: torch.Tensor | None = None,
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor | None]:
        """Each stage's output (``r^v``, ``r^a``, ``r^p``) and the visual attention weights."""
        parts: dict[str, torch.Tensor] = {}
        attention = None
        if self.visual is not None:
            parts["frames"], attention = self.visual(frames, lengths)
        if self.auditory is not None:
            parts["audio"] = self.auditory(audio)
        if self.proprio is not None:
            parts["proprio"] = self.proprio(proprio)
        return parts, attention

    def forward(self, **inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Class logits ``[B, K]`` and the attention weights ``[B, T]`` (None without attention)."""
        parts, attention = self.represent(**inputs)
        return self.head(torch.cat(self.stream_dropout(list(parts.values())), dim=1)), attention
