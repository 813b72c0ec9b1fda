"""The paper's figures, drawn with matplotlib from aggregated run results."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from clue_ai.metrics import MeanStd

METRIC_NAMES = {"precision": "Precision", "recall": "Recall", "f1": "F-score", "accuracy": "Accuracy"}


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def _draw_confusion(ax, matrix: np.ndarray, classes: Sequence[str], title: str) -> None:
    ax.imshow(matrix, vmin=0, vmax=1, cmap="Blues")
    ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(classes)), classes, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=10)
    for i in range(len(classes)):
        for j in range(len(classes)):
            value = matrix[i, j]
            ax.text(
                j, i, f"{value:.2f}", ha="center", va="center", fontsize=7, color="white" if value > 0.5 else "black"
            )


def confusion_grid_png(matrices: Mapping[str, np.ndarray], classes: Sequence[str]) -> bytes:
    """Mean normalised confusion matrices side by side, one per variant (the paper's Fig. 7)."""
    n = len(matrices)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.8 * cols, 4.4 * rows), squeeze=False)
    for ax, (label, matrix) in zip(axes.flat, matrices.items(), strict=False):
        _draw_confusion(ax, matrix, classes, label)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    return _png(fig)


@dataclass(frozen=True)
class NoiseSeries:
    """One variant's noise sweep: F-score (mean over seeds) per level and the pooled 95 % CI (percent)."""

    levels: Sequence[float]
    f1: Sequence[MeanStd]
    cis: Sequence[tuple[float, float]]


def noise_bars_png(series: Mapping[str, NoiseSeries], title: str, chance: float | None = None) -> bytes:
    """F-score per pixel-dropout probability, one bar per variant and level, with 95 % CIs as error bars, and
    the F-score of guessing uniformly (``chance``, 0..1) as a dashed line."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    levels = sorted({p for s in series.values() for p in s.levels})
    width = 0.8 / len(series)
    shades = np.linspace(0.45, 0.75, len(series)) if len(series) > 1 else [0.45]
    for k, (label, s) in enumerate(series.items()):
        x = np.array([levels.index(p) for p in s.levels]) + (k - (len(series) - 1) / 2) * width
        means = np.array([100 * v.mean for v in s.f1])
        low = np.array([lo for lo, _ in s.cis])
        high = np.array([hi for _, hi in s.cis])
        errors = np.clip(np.vstack([means - low, high - means]), 0, None)
        name = label if len(series) > 1 else "mean over seeds"
        ax.bar(x, means, width, yerr=errors, capsize=3, color=str(shades[k]), label=f"{name}, 95 % CI")
    ax.set_xticks(range(len(levels)), [f"{p:.1f}" for p in levels])
    if chance is not None:
        ax.axhline(100 * chance, color="0.2", linestyle="--", linewidth=0.8, label="chance (uniform guess)")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("pixel-dropout probability on test images")
    ax.set_ylabel("F-score (%)")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def metric_bars_png(results: Mapping[str, Mapping[str, MeanStd]], metrics: Sequence[str], title: str) -> bytes:
    """Grouped bars: per metric, one bar per variant (the paper's audio-kernel figure)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    variants = list(results)
    width = 0.8 / max(1, len(variants))
    shades = np.linspace(0.75, 0.3, len(variants))
    x = np.arange(len(metrics))
    for k, variant in enumerate(variants):
        means = [100 * results[variant][m].mean for m in metrics]
        stds = [100 * results[variant][m].std for m in metrics]
        ax.bar(
            x + (k - (len(variants) - 1) / 2) * width,
            means,
            width,
            yerr=stds,
            capsize=3,
            color=str(shades[k]),
            label=variant,
        )
    ax.set_xticks(x, [METRIC_NAMES.get(m, m) for m in metrics])
    ax.set_ylabel("score (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def gradcam_png(image: np.ndarray, heatmap: np.ndarray, title: str) -> bytes:
    """The camera frame beside its class activation map overlaid on it (the paper's Grad-CAM figure)."""
    fig, axes = plt.subplots(1, 2, figsize=(8, 4))
    axes[0].imshow(image)
    axes[0].set_title("camera frame", fontsize=10)
    axes[1].imshow(image)
    axes[1].imshow(heatmap, cmap="jet", alpha=0.45, vmin=0, vmax=1)
    axes[1].set_title(title, fontsize=10)
    for ax in axes:
        ax.axis("off")
    return _png(fig)
