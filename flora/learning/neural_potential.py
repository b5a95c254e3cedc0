"""The "neural potential" ablation (paper VI-D, Table III "− Symbolic Function"): a small transformer
in place of the symbolic program, on the same flows, trained to the same objective.

Input. Each frame of a demo becomes one token of per-RoI features, in the task spec's RoI order:
the RoI's centroid in the canonical frame (``flora.potential.primitives.centroid``, the same
quantity the programs see) and its displacement from the first frame — ``6 × num_rois`` numbers,
standardised with the training frames' mean and spread. A sinusoidal encoding of the step index is
added (a transformer's usual positional input; it is also what lets the network "interpolate the
temporal progression" of the demos, the failure mode the paper reports).

Model. A pre-norm ``nn.TransformerEncoder`` (``layers`` × width ``width``) with a **causal** mask —
the output at step t depends on frames 0..t only, so it could run online — and two heads per
step: the potential ``p_t = sigmoid(·)`` in (0, 1) (bounded like the programs' ``stage_progress``
potentials, so the ranking and PBRS terms below cannot be won by scaling) and stage logits.
Unlike a program, the potential depends on the whole history, not only on (o_t, o_0).

Objective. J's terms are indicator functions and ranks, which have no gradient, so training
minimises a relaxation of each, weighted by the same λs:

* ``C_stage`` (accuracy against the labels)  →  cross-entropy of the stage logits;
* ``C_prog`` (Spearman of p_t with time)     →  a pairwise soft-rank loss: the mean over every pair
  s < t of a demo of ``softplus(−(p_t − p_s) / τ)`` — Spearman is the correlation of ranks, and it
  is maximal exactly when every later step ranks above every earlier one;
* ``C_pbrs`` (fraction of γp_{t+1} − p_t ≥ 0) →  a hinge ``relu(m − (γp_{t+1} − p_t))`` averaged over
  steps, the convex upper bound of the indicator's complement (margin ``m`` keeps steps off the
  boundary the indicator counts from).

The trained network is then scored with the exact J (:func:`flora.learning.surrogate.surrogate_objective`)
on the training and validation demos, like any program. Training is seeded and runs on CPU with an
explicit thread count (the machines are shared; torch's default oversubscribes them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from flora.flow.motion_flow import MotionFlow
from flora.learning.frame_cnn import TorchThreads
from flora.learning.surrogate import SurrogateScore, SurrogateWeights, surrogate_objective
from flora.potential.primitives import centroid

__all__ = ["FlowTransformer", "NeuralPotential", "NeuralPotentialConfig", "flow_features"]


@dataclass(frozen=True)
class NeuralPotentialConfig:
    """Architecture, training budget and the relaxation's constants."""

    width: int = 32
    """Token width d_model."""
    layers: int = 2
    """Transformer encoder layers."""
    heads: int = 4
    """Attention heads (``width`` must be divisible by it)."""
    dropout: float = 0.1
    """Dropout inside the encoder layers (a few demos are easy to memorise)."""
    causal: bool = True
    """Mask attention to frames 0..t, so the potential at t never looks ahead."""
    positional: bool = True
    """Add a sinusoidal encoding of the step index to each token."""
    steps: int = 300
    """Full-batch Adam steps over the training demos."""
    lr: float = 3e-3
    weight_decay: float = 1e-4
    gamma: float = 0.99
    """γ of the PBRS term, as in J."""
    weights: SurrogateWeights = field(default_factory=SurrogateWeights)
    """λ1..λ3 of J, used for both the relaxed loss and the exact score."""
    rank_temperature: float = 0.05
    """τ of the pairwise soft-rank loss, in units of the potential (which lies in (0, 1))."""
    pbrs_margin: float = 0.002
    """m of the PBRS hinge."""
    threads: int = 1
    """torch intra-op threads while training and predicting (restored afterwards)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.width < 1 or self.layers < 1 or self.heads < 1 or self.width % self.heads:
            raise ValueError(f"width {self.width} must be a positive multiple of heads {self.heads}; layers >= 1")
        if self.steps < 0 or self.lr <= 0 or self.rank_temperature <= 0 or self.threads < 1:
            raise ValueError("steps >= 0, lr > 0, rank_temperature > 0 and threads >= 1 are required")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")


def flow_features(flows: Sequence[MotionFlow], rois: Sequence[str]) -> np.ndarray:
    """(T, 6·R) per-frame features; per RoI, in order: its centroid (3), its displacement from frame 0 (3); metres."""
    if not flows:
        raise ValueError("flow_features needs at least one frame")
    cents = np.array([[centroid(f, r) for r in rois] for f in flows], dtype=np.float64)  # (T, R, 3)
    disp = cents - cents[:1]
    return np.concatenate([cents, disp], axis=2).reshape(len(flows), -1)


def _sinusoid(length: int, width: int) -> torch.Tensor:
    position = torch.arange(length, dtype=torch.float32)[:, None]
    rate = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10_000.0) / width))
    out = torch.zeros(length, width)
    out[:, 0::2] = torch.sin(position * rate)
    out[:, 1::2] = torch.cos(position * rate[: width // 2])
    return out


class FlowTransformer(nn.Module):
    """Flow-feature tokens → (potential in (0, 1), stage logits) per step."""

    def __init__(self, features: int, num_stages: int, config: NeuralPotentialConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = nn.Linear(features, config.width)
        layer = nn.TransformerEncoderLayer(config.width, config.heads, dim_feedforward=2 * config.width,
                                           dropout=config.dropout, batch_first=True, norm_first=True)
        # Nested tensors are an inference fast path that pre-norm layers do not support; off avoids a warning.
        self.encoder = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(config.width)
        self.potential_head = nn.Linear(config.width, 1)
        self.stage_head = nn.Linear(config.width, num_stages)

    def forward(self, x: torch.Tensor, padding: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` (B, T, F), ``padding`` (B, T) True where padded → potentials (B, T), stage logits (B, T, K)."""
        _, length, _ = x.shape
        h = self.embed(x)
        if self.config.positional:
            h = h + _sinusoid(length, self.config.width).to(h.dtype)
        # Boolean masks for both (True = may not attend), as torch wants one mask type for the two.
        mask = torch.triu(torch.ones(length, length, dtype=torch.bool), diagonal=1) if self.config.causal else None
        h = self.norm(self.encoder(h, mask=mask, src_key_padding_mask=padding, is_causal=self.config.causal))
        return torch.sigmoid(self.potential_head(h)).squeeze(-1), self.stage_head(h)


def relaxed_losses(potentials: torch.Tensor, logits: torch.Tensor, labels: torch.Tensor, valid: torch.Tensor,
                   config: NeuralPotentialConfig) -> dict[str, torch.Tensor]:
    """The three relaxed terms (module docstring), each a mean over the batch's demos; (B, T) inputs."""
    stage_terms, prog_terms, pbrs_terms = [], [], []
    for b in range(potentials.shape[0]):
        n = int(valid[b].sum())
        p, lg, lab = potentials[b, :n], logits[b, :n], labels[b, :n]
        stage_terms.append(nn.functional.cross_entropy(lg, lab))
        if n >= 2:
            diff = p[None, :] - p[:, None]  # diff[s, t] = p_t - p_s
            later = torch.triu(torch.ones(n, n, dtype=torch.bool), diagonal=1)
            prog_terms.append(nn.functional.softplus(-diff[later] / config.rank_temperature).mean())
            pbrs_terms.append(torch.relu(config.pbrs_margin - (config.gamma * p[1:] - p[:-1])).mean())
    zero = potentials.sum() * 0.0
    return {
        "stage": torch.stack(stage_terms).mean(),
        "prog": torch.stack(prog_terms).mean() if prog_terms else zero,
        "pbrs": torch.stack(pbrs_terms).mean() if pbrs_terms else zero,
    }


class NeuralPotential:
    """A :class:`FlowTransformer` trained on labelled demos and scored with the exact J."""

    def __init__(self, rois: Sequence[str], num_stages: int, config: NeuralPotentialConfig | None = None) -> None:
        if num_stages < 1 or not rois:
            raise ValueError("need at least one RoI and one stage")
        self.rois = tuple(rois)
        self.num_stages = int(num_stages)
        self.config = config or NeuralPotentialConfig()
        with torch.random.fork_rng(devices=[]):  # seeded without touching the caller's global RNG
            torch.manual_seed(self.config.seed)
            self.model = FlowTransformer(6 * len(self.rois), self.num_stages, self.config)
        self._mean = np.zeros(6 * len(self.rois))
        self._std = np.ones(6 * len(self.rois))
        self.history: list[dict[str, float]] = []
        """Per training step: the total relaxed loss and each term (to see that training happened)."""

    def _tensor(self, flows: Sequence[MotionFlow]) -> torch.Tensor:
        return torch.from_numpy(((flow_features(flows, self.rois) - self._mean) / self._std).astype(np.float32))

    def fit(self, demos: Sequence[Sequence[MotionFlow]], labels: Sequence[np.ndarray]) -> NeuralPotential:
        """Train on ``demos`` (lists of flows) with their per-step stage ``labels``; returns self."""
        if not demos or len(demos) != len(labels):
            raise ValueError(f"{len(demos)} demos but {len(labels)} label sequences")
        feats = [flow_features(d, self.rois) for d in demos]
        for f, lab in zip(feats, labels, strict=True):
            if len(lab) != len(f):
                raise ValueError(f"a demo has {len(f)} frames but {len(lab)} labels")
        pooled = np.concatenate(feats)
        self._mean = pooled.mean(axis=0)
        self._std = np.where(pooled.std(axis=0) > 1e-6, pooled.std(axis=0), 1.0)  # still RoIs: no division by 0
        length = max(len(f) for f in feats)
        x = torch.zeros(len(feats), length, pooled.shape[1], dtype=torch.float32)
        y = torch.zeros(len(feats), length, dtype=torch.long)
        valid = torch.zeros(len(feats), length, dtype=torch.bool)
        for b, (f, lab) in enumerate(zip(feats, labels, strict=True)):
            x[b, : len(f)] = torch.from_numpy(((f - self._mean) / self._std).astype(np.float32))
            y[b, : len(f)] = torch.as_tensor(np.clip(np.asarray(lab, dtype=np.int64), 0, self.num_stages - 1))
            valid[b, : len(f)] = True
        w = self.config.weights
        optimiser = torch.optim.AdamW(self.model.parameters(), lr=self.config.lr,
                                      weight_decay=self.config.weight_decay)
        self.model.train()
        with TorchThreads(self.config.threads), torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.seed + 1)  # dropout masks
            for _ in range(self.config.steps):
                potentials, logits = self.model(x, ~valid)
                terms = relaxed_losses(potentials, logits, y, valid, self.config)
                loss = w.lambda_stage * terms["stage"] + w.lambda_prog * terms["prog"] + w.lambda_pbrs * terms["pbrs"]
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                self.history.append({"loss": loss.item(), **{k: v.item() for k, v in terms.items()}})
        self.model.eval()
        return self

    def predict(self, flows: Sequence[MotionFlow]) -> tuple[np.ndarray, np.ndarray]:
        """Potentials (T,) float64 and predicted stages (T,) int64 of one trajectory."""
        with TorchThreads(self.config.threads), torch.no_grad():
            potentials, logits = self.model(self._tensor(flows)[None])
        return potentials[0].numpy().astype(np.float64), logits[0].argmax(-1).numpy().astype(np.int64)

    def score(self, demos: Sequence[Sequence[MotionFlow]], labels: Sequence[np.ndarray]) -> SurrogateScore:
        """The exact J on labelled demos, as for a program."""
        triples = []
        for flows, lab in zip(demos, labels, strict=True):
            p, stages = self.predict(flows)
            triples.append((p, stages, np.asarray(lab)))
        return surrogate_objective(triples, self.config.gamma, self.config.weights)
