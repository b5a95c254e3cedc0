"""A pixel progress regressor: a small CNN regressing t/T from single RGB frames of the demos.

Our own stand-in for the family of pixel-based learned rewards the paper compares with (LIV-FT,
VLC: image encoders fine-tuned on the 5 demos of a task to predict progress). It is *not* any of
those published models — no pretrained weights can be used here — and is labelled as such in every
table. What it shares with them is the input (pixels of one camera) and the training signal
(the demos' normalised time), which is what makes such rewards sensitive to viewpoint, colour and
position shifts.

Frames are resized to ``size``² and scaled to [0, 1]; training adds small random translations
(± ``shift`` pixels) so the network cannot key on exact pixel positions alone. Output: sigmoid,
so the predicted progress lies in (0, 1) like the symbolic potentials. Seeded, CPU, an explicit
thread count (the machines are shared).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

__all__ = ["PixelProgressConfig", "PixelProgressRegressor"]


@dataclass(frozen=True)
class PixelProgressConfig:
    size: int = 64
    """Input side in pixels."""
    width: int = 16
    """Channels of the first conv layer (doubled per layer)."""
    epochs: int = 60
    batch: int = 32
    lr: float = 1e-3
    shift: int = 4
    """Random translation in pixels during training."""
    threads: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.size < 16 or self.width < 1 or self.epochs < 0 or self.batch < 1 or self.lr <= 0 or self.threads < 1:
            raise ValueError(f"bad PixelProgressConfig: {self}")


def _net(width: int) -> nn.Module:
    # GroupNorm after each conv: without it a few hundred steps on ~200 frames could stall at the
    # constant 0.5 prediction (seen on lever-pull).
    w = width
    return nn.Sequential(
        nn.Conv2d(3, w, 5, stride=2, padding=2), nn.GroupNorm(4, w), nn.ReLU(),
        nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.GroupNorm(4, 2 * w), nn.ReLU(),
        nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), nn.GroupNorm(4, 4 * w), nn.ReLU(),
        nn.Conv2d(4 * w, 4 * w, 3, stride=2, padding=1), nn.GroupNorm(4, 4 * w), nn.ReLU(),
        nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(4 * w, 32), nn.ReLU(), nn.Linear(32, 1),
    )


class PixelProgressRegressor:
    def __init__(self, config: PixelProgressConfig | None = None) -> None:
        self.config = config or PixelProgressConfig()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.seed)
            self.net = _net(self.config.width)
        self.history: list[float] = []
        """Mean training loss per epoch (to see that training happened)."""

    def _prep(self, frames: np.ndarray) -> torch.Tensor:
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"frames must be (T, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}")
        s = self.config.size
        small = np.stack([cv2.resize(f, (s, s), interpolation=cv2.INTER_AREA) for f in frames])
        return torch.from_numpy(small).permute(0, 3, 1, 2).float() / 255.0

    def fit(self, demos: Sequence[np.ndarray]) -> PixelProgressRegressor:
        """Train on demos given as (T, H, W, 3) uint8 frame stacks; target of frame t is t / (T − 1)."""
        if not demos:
            raise ValueError("need at least one demo")
        x = torch.cat([self._prep(d) for d in demos])
        y = torch.cat([torch.linspace(0.0, 1.0, len(d)) for d in demos])
        cfg = self.config
        opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        old = torch.get_num_threads()
        torch.set_num_threads(cfg.threads)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(cfg.seed + 1)
                self.net.train()
                for _ in range(cfg.epochs):
                    perm = torch.randperm(len(x))
                    total = 0.0
                    for i in range(0, len(x), cfg.batch):
                        idx = perm[i:i + cfg.batch]
                        xb = x[idx]
                        if cfg.shift:
                            dx, dy = (int(v) for v in torch.randint(-cfg.shift, cfg.shift + 1, (2,)))
                            xb = torch.roll(xb, shifts=(dy, dx), dims=(2, 3))
                        pred = torch.sigmoid(self.net(xb)[:, 0])
                        loss = nn.functional.mse_loss(pred, y[idx])
                        opt.zero_grad()
                        loss.backward()
                        opt.step()
                        total += loss.item() * len(idx)
                    self.history.append(total / len(x))
            self.net.eval()
        finally:
            torch.set_num_threads(old)
        return self

    def predict(self, frames: np.ndarray) -> np.ndarray:
        """(T,) predicted progress in (0, 1) of each frame."""
        old = torch.get_num_threads()
        torch.set_num_threads(self.config.threads)
        try:
            with torch.no_grad():
                out = torch.sigmoid(self.net(self._prep(frames))[:, 0])
        finally:
            torch.set_num_threads(old)
        return out.numpy().astype(np.float64)
