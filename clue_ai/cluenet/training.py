"""Training and inference loops of the CLUE-AI network over precomputed inputs.

* **Inputs.** Visual features come from the feature store (one ``[T_i, D]`` array per episode);
  a batch pads them with zeros to its longest sequence and passes the real lengths, which the
  network packs and masks. MFCC and gripper arrays have a fixed shape per preprocessing config.
* **Loss.** Cross-entropy with class weights ``w_c = N / (K · n_c)`` (N training episodes, K
  classes, n_c episodes of class c): a class half as frequent as average counts twice as much;
  classes absent from the training set get weight 0 (they never occur as targets). PyTorch's
  weighted mean divides by the summed weights of the batch's targets.
* **Optimiser.** Adam (lr 1e-4 in the paper; PyTorch's fused kernel), mini-batches shuffled by a
  ``torch.Generator`` seeded with the run's seed.
* **Reproducibility.** The caller seeds parameter initialisation and dropout
  (:func:`seeded`), shuffling uses its own generator, and deterministic algorithms are
  switched on for the duration (CPU kernels are deterministic for a fixed thread count; on CUDA
  ``CUBLAS_WORKSPACE_CONFIG`` is set as PyTorch requires).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from sklearn.metrics import f1_score
from torch import nn

from clue_ai.cluenet.network import ClueAINet


@dataclass
class ModelInputs:
    """The network inputs of a list of episodes (None for modalities the model does not use)."""

    frames: list[np.ndarray] | None = None  # each [T_i, D]
    audio: np.ndarray | None = None  # [N, n_mfcc, F]
    proprio: np.ndarray | None = None  # [N, 2, S]

    def __len__(self) -> int:
        for value in (self.frames, self.audio, self.proprio):
            if value is not None:
                return len(value)
        return 0

    def batch(self, indices: Sequence[int], device: str | torch.device) -> dict[str, torch.Tensor]:
        """Tensors for the network's keyword arguments, frames zero-padded to the longest sequence."""
        out: dict[str, torch.Tensor] = {}
        if self.frames is not None:
            seqs = [self.frames[i] for i in indices]
            lengths = [len(s) for s in seqs]
            padded = np.zeros((len(seqs), max(lengths), seqs[0].shape[1]), dtype=np.float32)
            for k, seq in enumerate(seqs):
                padded[k, : len(seq)] = seq
            out["frames"] = torch.from_numpy(padded).to(device)
            out["lengths"] = torch.tensor(lengths, dtype=torch.long)
        if self.audio is not None:
            out["audio"] = torch.from_numpy(self.audio[list(indices)]).to(device)
        if self.proprio is not None:
            out["proprio"] = torch.from_numpy(self.proprio[list(indices)]).to(device)
        return out


def class_weights(targets: np.ndarray, n_classes: int) -> torch.Tensor:
    """``w_c = N / (K · n_c)`` for the classes present, 0 for absent ones."""
    counts = np.bincount(targets, minlength=n_classes).astype(np.float64)
    weights = np.divide(len(targets), n_classes * counts, out=np.zeros(n_classes), where=counts > 0)
    return torch.tensor(weights, dtype=torch.float32)


VISUAL_STD_FLOOR = 0.1
"""A visual feature's std is floored at this fraction of the mean std over features."""


def standardise(net: ClueAINet, inputs: ModelInputs) -> None:
    """Set every stage's per-feature (visual) or per-channel (audio, gripper) mean and std from the training inputs.

    Unscaled ReLU maps of a frozen backbone (25 088 non-negative values for VGG16) saturate the
    LSTM's gates; standardised, the visual stream learns whatever the backbone's weights.
    """
    if net.visual is not None:
        # every real training frame, as the recurrence sees it (relative to its episode's first, if so configured)
        frames = np.concatenate([net.visual.referenced(torch.from_numpy(f)[None])[0].numpy() for f in inputs.frames])
        std = frames.std(axis=0, dtype=np.float64)
        net.visual.mean.copy_(torch.from_numpy(frames.mean(axis=0, dtype=np.float64)))
        net.visual.std.copy_(torch.from_numpy(np.maximum(std, VISUAL_STD_FLOOR * std.mean() + 1e-12)))
    for stage, values, axes in ((net.auditory, inputs.audio, (0, 2)), (net.proprio, inputs.proprio, (0, 2))):
        if stage is not None:
            stage.mean.copy_(torch.from_numpy(values.mean(axis=axes)))
            stage.std.copy_(torch.from_numpy(np.maximum(values.std(axis=axes), 1e-6)))


@contextlib.contextmanager
def deterministic() -> Iterator[None]:
    """Deterministic kernels for the duration, restored afterwards (every fit, alone or stacked, runs under it).

    Deterministic mode would also fill every ``torch.empty`` with NaN, a guard against reading
    uninitialised memory that the network never does; it is switched off because it doubled the
    cost of the 200 MB gradient of the LSTM's input weights each step (docs/model.md, Performance).
    """
    previous = torch.are_deterministic_algorithms_enabled()
    previous_fill = torch.utils.deterministic.fill_uninitialized_memory
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.utils.deterministic.fill_uninitialized_memory = False
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous)
        torch.utils.deterministic.fill_uninitialized_memory = previous_fill


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Seed torch's RNG (init, dropout) and use deterministic kernels, restoring both afterwards."""
    devices = list(range(torch.cuda.device_count()))
    with torch.random.fork_rng(devices=devices), deterministic():
        torch.manual_seed(seed)
        yield


@dataclass(frozen=True)
class TrainConfig:
    epochs: int
    lr: float
    batch_size: int
    seed: int
    device: str


def train(
    net: ClueAINet,
    inputs: ModelInputs,
    targets: np.ndarray,
    config: TrainConfig,
    on_epoch: Callable[[int, float, float], None] | None = None,
) -> list[float]:
    """Train ``net`` in place; returns the mean loss of each epoch.

    ``on_epoch(epoch, mean_loss, train_f1)`` is called after each epoch; ``train_f1`` is the
    weighted F1 of the epoch's own (training-mode) predictions, a cheap "higher is better" signal.
    """
    n_classes = net.head[-1].out_features
    loss_fn = nn.CrossEntropyLoss(weight=class_weights(targets, n_classes).to(config.device))
    # the fused kernel is ~5x faster than the per-tensor loop on CPU (the LSTM's input weights are large)
    fused = torch.device(config.device).type in ("cpu", "cuda")
    optimiser = torch.optim.Adam(net.parameters(), lr=config.lr, fused=fused)
    shuffler = torch.Generator().manual_seed(config.seed)
    target_tensor = torch.from_numpy(targets.astype(np.int64))
    losses = []
    for epoch in range(config.epochs):
        net.train()
        order = torch.randperm(len(targets), generator=shuffler).tolist()
        total, predicted = 0.0, np.empty(len(targets), dtype=np.int64)
        for start in range(0, len(order), config.batch_size):
            batch = order[start : start + config.batch_size]
            logits, _ = net(**inputs.batch(batch, config.device))
            loss = loss_fn(logits, target_tensor[batch].to(config.device))
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
            predicted[batch] = logits.argmax(dim=1).cpu().numpy()
        losses.append(total / len(targets))
        if on_epoch is not None:
            on_epoch(epoch, losses[-1], float(f1_score(targets, predicted, average="weighted", zero_division=0)))
    return losses


def predict(
    net: ClueAINet, inputs: ModelInputs, batch_size: int, device: str
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """Class probabilities ``[N, K]`` and each episode's attention weights over its real frames."""
    net.eval()
    probabilities, attention = [], []
    with torch.inference_mode():
        for start in range(0, len(inputs), batch_size):
            batch = list(range(start, min(start + batch_size, len(inputs))))
            tensors = inputs.batch(batch, device)
            logits, weights = net(**tensors)
            probabilities.append(torch.softmax(logits, dim=1).double().cpu().numpy())
            if weights is not None:
                lengths = tensors["lengths"].tolist()
                attention += [w[:n] for w, n in zip(weights.double().cpu().numpy(), lengths, strict=True)]
    return np.concatenate(probabilities), (attention if net.visual is not None and net.visual.attention else None)
