"""The small frame CNN shared by the models that read pixels (progress regressor, success classifier).

Frames are resized to ``size``² and scaled to [0, 1]; four strided convolutions with GroupNorm
(without it a few hundred steps on ~200 frames could stall at a constant prediction, seen on
lever-pull), global average pooling and a two-layer head with one output (a logit). CPU-sized: at
64² it scores a frame in well under a millisecond.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

__all__ = ["TorchThreads", "frame_cnn", "frames_to_tensor", "random_shift"]


def frame_cnn(width: int) -> nn.Module:
    """(N, 3, S, S) in [0, 1] → (N, 1) logits; ``width`` channels in the first layer, doubled per layer."""
    w = width
    return nn.Sequential(
        nn.Conv2d(3, w, 5, stride=2, padding=2), nn.GroupNorm(4, w), nn.ReLU(),
        nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.GroupNorm(4, 2 * w), nn.ReLU(),
        nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), nn.GroupNorm(4, 4 * w), nn.ReLU(),
        nn.Conv2d(4 * w, 4 * w, 3, stride=2, padding=1), nn.GroupNorm(4, 4 * w), nn.ReLU(),
        nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(4 * w, 32), nn.ReLU(), nn.Linear(32, 1),
    )


def frames_to_tensor(frames: np.ndarray, size: int) -> torch.Tensor:
    """(T, H, W, 3) uint8 RGB → (T, 3, size, size) float in [0, 1] (area-resampled)."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (T, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}")
    small = np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])
    return torch.from_numpy(small).permute(0, 3, 1, 2).float() / 255.0


def random_shift(batch: torch.Tensor, shift: int) -> torch.Tensor:
    """One random translation of up to ± ``shift`` pixels for the whole batch (wrapping at the edges)."""
    if not shift:
        return batch
    dx, dy = (int(v) for v in torch.randint(-shift, shift + 1, (2,)))
    return torch.roll(batch, shifts=(dy, dx), dims=(2, 3))


class TorchThreads:
    """torch's intra-op thread count set for a block and restored after (a library should not leak it)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.before = 0

    def __enter__(self) -> None:
        self.before = torch.get_num_threads()
        torch.set_num_threads(self.n)

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self.before)
