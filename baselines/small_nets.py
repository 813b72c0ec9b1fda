"""What the baselines' small torch networks (Violet-LSTM, FINO-Net) share: one thread and balanced class weights."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


def inverse_frequency_weights(labels: torch.Tensor, n_classes: int) -> torch.Tensor:
    """Class weights ``n / (classes present · count)`` (scikit-learn's "balanced"); 0 for an absent class."""
    counts = torch.bincount(labels, minlength=n_classes).float()
    return torch.where(counts > 0, len(labels) / (torch.count_nonzero(counts) * counts.clamp(min=1)), 0.0)


@contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one intra-op thread: the networks are tiny, so more threads only add synchronisation
    (a Violet-LSTM test fit took 13.6 s on two busy cores, 2.7 s on one), and the result does not depend on
    the machine's core count."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
