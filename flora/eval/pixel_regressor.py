"""A pixel progress regressor: a small CNN regressing t/T from single RGB frames of the demos.

Our own stand-in for the family of pixel-based learned rewards the paper compares with (LIV-FT,
VLC: image encoders fine-tuned on the 5 demos of a task to predict progress). It is *not* any of
those published models — no pretrained weights can be used here — and is labelled as such in every
table. What it shares with them is the input (pixels of one camera) and the training signal
(the demos' normalised time), which is what makes such rewards sensitive to viewpoint, colour and
position shifts.

The network is :func:`flora.learning.frame_cnn.frame_cnn`. Frames are resized to ``size``² and
scaled to [0, 1]; training adds small random translations
(± ``shift`` pixels) so the network cannot key on exact pixel positions alone. Output: sigmoid,
so the predicted progress lies in (0, 1) like the symbolic potentials. Seeded, CPU, an explicit
thread count (the machines are shared).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from flora.learning.frame_cnn import TorchThreads, frame_cnn, frames_to_tensor, random_shift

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


class PixelProgressRegressor:
    def __init__(self, config: PixelProgressConfig | None = None) -> None:
        self.config = config or PixelProgressConfig()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.seed)
            self.net = frame_cnn(self.config.width)
        self.history: list[float] = []
        """Mean training loss per epoch (to see that training happened)."""

    def _prep(self, frames: np.ndarray) -> torch.Tensor:
        return frames_to_tensor(frames, self.config.size)

    def fit(self, demos: Sequence[np.ndarray]) -> PixelProgressRegressor:
        """Train on demos given as (T, H, W, 3) uint8 frame stacks; target of frame t is t / (T − 1)."""
        if not demos:
            raise ValueError("need at least one demo")
        x = torch.cat([self._prep(d) for d in demos])
        y = torch.cat([torch.linspace(0.0, 1.0, len(d)) for d in demos])
        cfg = self.config
        opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        with TorchThreads(cfg.threads), torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed + 1)
            self.net.train()
            for _ in range(cfg.epochs):
                perm = torch.randperm(len(x))
                total = 0.0
                for i in range(0, len(x), cfg.batch):
                    idx = perm[i:i + cfg.batch]
                    pred = torch.sigmoid(self.net(random_shift(x[idx], cfg.shift))[:, 0])
                    loss = nn.functional.mse_loss(pred, y[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    total += loss.item() * len(idx)
                self.history.append(total / len(x))
        self.net.eval()
        return self

    def predict(self, frames: np.ndarray) -> np.ndarray:
        """(T,) predicted progress in (0, 1) of each frame."""
        with TorchThreads(self.config.threads), torch.no_grad():
            out = torch.sigmoid(self.net(self._prep(frames))[:, 0])
        return out.numpy().astype(np.float64)
