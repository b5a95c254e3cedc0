"""DINOv2 relocation back end: dense patch features from weights in a local directory (paper IV-A).

The paper relocates RoIs with DINOv2's dense correspondences, which survive changes of
viewpoint and object appearance that defeat SIFT. No weights ship with FLORA and none are
downloaded: point ``weights_dir`` at a directory a user has (``save_pretrained`` output or a
snapshot of ``facebook/dinov2-small``: ``config.json`` + ``model.safetensors``), and it is loaded
with ``local_files_only=True``.

Matching: both images are resized so each side is a multiple of the patch size (short side
``input_size``), ImageNet-normalised, and embedded; patch tokens are L2-normalised. For each RoI,
reference patches inside its box (on the object, when the spec has a reference depth) are matched
to patches of the new frame (above the table, when a valid mask is given) by *mutual* nearest
neighbour with cosine similarity at least ``min_similarity``; the patch centres go through the same
RANSAC box fit and confidence as SIFT (:func:`flora.flow.relocate.fit_box`), so the acceptance
rules and the loud failure are the same.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from flora.flow.relocate import (
    RelocationConfig,
    RelocationError,
    RoiLocation,
    check_foreground,
    check_rgb,
    fit_box,
    with_masks,
)
from flora.flow.roi import RoiSpec

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class DinoConfig:
    """Feature extraction and matching settings of the DINOv2 back end."""

    input_size: int = 224  # short side fed to the model (rounded to a multiple of the patch size)
    min_similarity: float = 0.5  # cosine similarity a mutual-nearest-neighbour match needs
    min_valid_fraction: float = 0.5  # share of a frame patch's pixels that must be valid
    threads: int = 0  # torch threads while embedding (0: leave torch's setting alone)


class DinoRelocator:
    """Relocates RoIs by DINOv2 patch correspondences; same interface as ``SiftRelocator``."""

    def __init__(
        self,
        weights_dir: str | Path,
        config: DinoConfig | None = None,
        relocation: RelocationConfig | None = None,
        device: str = "cpu",
    ) -> None:
        self.weights_dir = Path(weights_dir)
        self.config = config or DinoConfig()
        # Patch matches are coarser than SIFT keypoints: a RANSAC threshold of about a patch.
        self.relocation = relocation or RelocationConfig(ransac_px=0.04, min_inliers=4, homography_min_matches=12)
        if not (self.weights_dir / "config.json").is_file():
            raise FileNotFoundError(
                f"{self.weights_dir}: no DINOv2 weights here (need config.json and "
                "model.safetensors, e.g. from save_pretrained); nothing is downloaded"
            )
        import torch
        from transformers import AutoModel

        self._torch = torch
        self.device = torch.device(device)
        self.model = AutoModel.from_pretrained(str(self.weights_dir), local_files_only=True).to(self.device).eval()
        model_config = self.model.config
        self.patch_size = int(getattr(model_config, "patch_size", 14))
        # Tokens before the patch grid: CLS, plus register tokens in the "with registers" variant.
        self.prefix_tokens = 1 + int(getattr(model_config, "num_register_tokens", 0) or 0)
        self.mean, self.std = _normalisation(self.weights_dir)
        self._cache: tuple[RoiSpec, np.ndarray, tuple[int, int], np.ndarray | None] | None = None

    # --- features ----------------------------------------------------------------------------------
    def _grid(self, height: int, width: int) -> tuple[int, int]:
        """(rows, cols) of the patch grid for an image of this size."""
        scale = self.config.input_size / min(height, width)
        return (max(1, round(height * scale / self.patch_size)), max(1, round(width * scale / self.patch_size)))

    def embed(self, rgb: np.ndarray) -> np.ndarray:
        """(rows, cols, C) L2-normalised patch features of an RGB image."""
        torch = self._torch
        rows, cols = self._grid(*rgb.shape[:2])
        resized = cv2.resize(rgb, (cols * self.patch_size, rows * self.patch_size), interpolation=cv2.INTER_AREA)
        x = (resized.astype(np.float32) / 255.0 - self.mean) / self.std
        tensor = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None].to(self.device)
        previous = torch.get_num_threads()
        if self.config.threads > 0:
            torch.set_num_threads(self.config.threads)
        try:
            with torch.inference_mode():
                tokens = self.model(pixel_values=tensor).last_hidden_state[0, self.prefix_tokens :]
        finally:
            if self.config.threads > 0:
                torch.set_num_threads(previous)
        feats = tokens.float().cpu().numpy().reshape(rows, cols, -1)
        return feats / np.maximum(np.linalg.norm(feats, axis=2, keepdims=True), 1e-8)

    @staticmethod
    def _centres(rows: int, cols: int, height: int, width: int) -> np.ndarray:
        """(rows * cols, 2) pixel centres (u, v) of the patches in the original image."""
        v = (np.arange(rows) + 0.5) * height / rows - 0.5
        u = (np.arange(cols) + 0.5) * width / cols - 0.5
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu.ravel(), vv.ravel()], axis=1)

    @staticmethod
    def _patch_fraction(mask: np.ndarray, rows: int, cols: int) -> np.ndarray:
        """Share of each patch's pixels that are set in ``mask`` (rows * cols,)."""
        return cv2.resize(mask.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA).ravel()

    def _reference(self, spec: RoiSpec) -> tuple[np.ndarray, np.ndarray | None]:
        if self._cache is not None and self._cache[0] is spec:
            return self._cache[1], self._cache[3]
        feats = self.embed(spec.reference_image)
        foreground = spec.reference_foreground()
        self._cache = (spec, feats, feats.shape[:2], foreground)
        return feats, foreground

    # --- relocation --------------------------------------------------------------------------------
    def relocate(self, spec: RoiSpec, rgb: np.ndarray, valid: np.ndarray | None = None) -> dict[str, RoiLocation]:
        rgb = check_rgb(rgb)
        cfg, rel = self.config, self.relocation
        ref_feats, foreground = self._reference(spec)
        w_ref, h_ref = spec.image_size
        r_rows, r_cols = ref_feats.shape[:2]
        ref_uv = self._centres(r_rows, r_cols, h_ref, w_ref)
        ref_flat = ref_feats.reshape(-1, ref_feats.shape[2])
        ref_fg = None if foreground is None else self._patch_fraction(foreground, r_rows, r_cols) > 0.0
        feats = self.embed(rgb)
        rows, cols = feats.shape[:2]
        uv = self._centres(rows, cols, rgb.shape[0], rgb.shape[1])
        flat = feats.reshape(-1, feats.shape[2])
        usable = np.ones(len(flat), dtype=bool)
        if valid is not None:
            usable = self._patch_fraction(valid, rows, cols) >= cfg.min_valid_fraction
        out = {}
        size = (rgb.shape[1], rgb.shape[0])
        for name in spec.names:
            inside = spec.boxes[name].contains(ref_uv)
            if ref_fg is not None and (inside & ref_fg).sum() >= rel.min_inliers:
                inside &= ref_fg
            src_idx = np.flatnonzero(inside)
            dst_pool = np.flatnonzero(usable)
            if len(src_idx) == 0 or len(dst_pool) == 0:
                raise RelocationError(
                    name,
                    0.0,
                    f"{len(src_idx)} reference patches in the box and {len(dst_pool)} usable frame patches",
                    rel.min_confidence,
                )
            sim = ref_flat[src_idx] @ flat[dst_pool].T  # (S, D) cosine similarities
            fwd = np.argmax(sim, axis=1)
            back = np.argmax(sim, axis=0)
            mutual = back[fwd] == np.arange(len(src_idx))
            strong = sim[np.arange(len(src_idx)), fwd] >= cfg.min_similarity
            keep = mutual & strong
            src = ref_uv[src_idx[keep]]
            dst = uv[dst_pool[fwd[keep]]]
            loc = fit_box(name, spec.boxes[name], src, dst, size, rel, method="dinov2")
            check_foreground(name, loc.box, valid, rel, loc.confidence)
            out[name] = loc
        return with_masks(spec, out, size)


def _normalisation(weights_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Image mean/std from ``preprocessor_config.json`` when present, else ImageNet's (DINOv2's)."""
    mean, std = _IMAGENET_MEAN, _IMAGENET_STD
    path = weights_dir / "preprocessor_config.json"
    if path.is_file():
        try:
            raw = json.loads(path.read_text())
            mean = tuple(float(v) for v in raw.get("image_mean", mean))
            std = tuple(float(v) for v in raw.get("image_std", std))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: unreadable image_mean/image_std ({exc})") from None
    if len(mean) != 3 or len(std) != 3 or not all(math.isfinite(s) and s > 0 for s in std):
        raise ValueError(f"{weights_dir}: image normalisation must be 3 means and 3 positive stds")
    return np.asarray(mean, dtype=np.float32), np.asarray(std, dtype=np.float32)
