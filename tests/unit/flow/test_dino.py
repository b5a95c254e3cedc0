"""The DINOv2 back end loads weights from a local directory (never the hub) and runs its matching path.

A tiny, randomly initialised DINOv2 stands in for real weights: its features mean nothing, so
these tests check loading, embedding shapes and the geometry/acceptance path, not accuracy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.flow.dino import DinoConfig, DinoRelocator
from flora.flow.relocate import RelocationError
from flora.flow.roi import Box, RoiSpec
from tests.unit.flow.scene import texture


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")
    torch.manual_seed(0)
    config = transformers.Dinov2Config(
        hidden_size=64, num_hidden_layers=2, num_attention_heads=2, intermediate_size=128, patch_size=14, image_size=224
    )
    path = tmp_path_factory.mktemp("tiny_dinov2")
    transformers.Dinov2Model(config).save_pretrained(path)
    return path


def _spec() -> RoiSpec:
    image = texture((160, 192), seed=3, blur=1.0)
    return RoiSpec.make(image, {"a": Box(20, 30, 70, 60), "b": Box(110, 80, 60, 60)}, origin="a", x_toward="b")


def test_loads_from_a_local_directory_and_embeds(tiny_weights: Path) -> None:
    relocator = DinoRelocator(tiny_weights)
    feats = relocator.embed(texture((160, 192), seed=1))
    rows, cols = relocator._grid(160, 192)
    assert feats.shape == (rows, cols, 64)
    assert np.allclose(np.linalg.norm(feats, axis=2), 1.0, atol=1e-5)


def test_matching_path_relocates_the_reference_onto_itself(tiny_weights: Path) -> None:
    spec = _spec()
    found = DinoRelocator(tiny_weights).relocate(spec, spec.reference_image)
    for name, box in spec.boxes.items():
        got = found[name]
        assert got.method == "dinov2" and got.confidence > 0.25
        # Patch centres snap to the patch grid: within a patch (about 10 px here) of the box.
        assert abs(got.box.x - box.x) < 12 and abs(got.box.y - box.y) < 12
        assert abs(got.box.w - box.w) < 16 and abs(got.box.h - box.h) < 16


def test_weak_matches_fail_loudly(tiny_weights: Path) -> None:
    spec = _spec()
    strict = DinoRelocator(tiny_weights, DinoConfig(min_similarity=1.01))  # nothing can match
    with pytest.raises(RelocationError, match="'a'"):
        strict.relocate(spec, spec.reference_image)


def test_missing_weights_are_an_error_not_a_download(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        DinoRelocator(tmp_path / "nowhere")
