"""Masked template matching on low-texture objects: colour-aware correlation and turns on the table.

The sim part renders peg_insert at 224x224 for seeds whose peg the old, colour-blind correlation
(each window centred on its own mean) could not place: the peg's checker turns with its yaw, so
its shading pattern alone matched at 0.67-0.73. The boxes are checked against the segmentation.
"""

from __future__ import annotations

import numpy as np
import pytest

from flora.flow.relocate import RelocationConfig, RelocationError, RoiLocation, SiftRelocator
from flora.flow.roi import Box, RoiSpec

H, W = 96, 128


def _shaded(h: int, w: int, colour: tuple[float, float, float]) -> np.ndarray:
    """A block of one colour with a smooth shading pattern (no features for SIFT)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    shade = 0.75 + 0.25 * np.sin(u / w * np.pi) * np.cos(v / h * np.pi / 2)
    return (np.array(colour, np.float32) * shade[..., None]).clip(0, 255)


def _scene(objects: list[tuple[int, int, tuple[float, float, float]]]) -> tuple[np.ndarray, np.ndarray]:
    """A frame with shaded 14x24 blocks at (u, v) of the given colours on a blank table, and its
    above-table mask."""
    rgb = np.full((H, W, 3), 90, np.float32)
    valid = np.zeros((H, W), bool)
    for u, v, colour in objects:
        rgb[v : v + 24, u : u + 14] = _shaded(24, 14, colour)
        valid[v : v + 24, u : u + 14] = True
    return rgb.astype(np.uint8), valid


ORANGE, BLUE = (230.0, 115.0, 25.0), (60.0, 80.0, 200.0)


def _spec() -> RoiSpec:
    image, _ = _scene([(20, 30, ORANGE)])
    # No reference depth: the template is the whole box, so the box is tight on the block.
    return RoiSpec.make(image, {"peg": [20, 30, 14, 24]}, origin="peg", x_toward="peg:bottom")


def test_the_template_match_prefers_the_objects_colour_over_a_look_alike() -> None:
    # A blue block with the very same shading stands nearer the reference position than the
    # orange one: per-window centring cannot tell them apart, the colour-aware match can.
    rgb, valid = _scene([(40, 36, BLUE), (90, 50, ORANGE)])
    found = SiftRelocator().relocate(_spec(), rgb, valid)["peg"]
    assert found.method == "template" and found.confidence >= 0.8
    assert np.allclose(found.box.center(), [90 + 7, 50 + 12], atol=1.5)


def test_an_object_of_another_colour_only_fails_loudly() -> None:
    rgb, valid = _scene([(60, 40, BLUE)])
    with pytest.raises(RelocationError) as info:
        SiftRelocator().relocate(_spec(), rgb, valid)
    assert info.value.roi == "peg" and info.value.score < RelocationConfig().template_min_score


@pytest.fixture(scope="module")
def peg_insert():
    pytest.importorskip("mujoco")
    from flora.flow.sim_support import SegmentationRenderer, boxes_from_masks, reference_spec_from_sim, roi_masks
    from flora.sim import make_env

    spec = reference_spec_from_sim("peg_insert", 224, seed=0)
    env = make_env("peg_insert", image_size=224)
    seg = SegmentationRenderer(env)

    def frame(seed: int):
        obs, _ = env.reset(seed=seed)
        masks = roi_masks(env, seg.render(env.data))
        return obs, masks, boxes_from_masks(masks)

    yield spec, env, frame
    seg.close()
    env.close()


@pytest.mark.parametrize("seed", [100002, 100011])
def test_peg_insert_peg_is_relocated_on_its_true_box(peg_insert, seed: int) -> None:
    from flora.flow.generator import FlowConfig, FlowGenerator

    spec, env, frame = peg_insert
    obs, masks, truth = frame(seed)
    k = env.camera_intrinsics()
    found = FlowGenerator(spec, FlowConfig()).relocate(obs["rgb"], obs["depth"], k)
    peg = found["peg"]
    assert peg.confidence >= RelocationConfig().template_min_score
    err_px = float(np.linalg.norm(peg.box.center() - truth["peg"].center()))
    err_m = err_px * float(np.median(obs["depth"][masks["peg"]])) / k.fx
    assert err_m < 0.01, f"peg box centre {err_px:.1f} px ({100 * err_m:.1f} cm) from the truth"


class _PlantedSift(SiftRelocator):
    """A relocator whose SIFT step returns a given fit: the block's reference box shifted by ``shift``."""

    def __init__(self, shift: tuple[float, float], confidence: float) -> None:
        super().__init__()
        self.shift, self.planted_confidence = shift, confidence

    def _by_features(self, name, spec, ref, uv, desc, size) -> RoiLocation:
        box = spec.boxes[name]
        moved = Box(box.x + self.shift[0], box.y + self.shift[1], box.w, box.h)
        transform = np.array([[1.0, 0.0, self.shift[0]], [0.0, 1.0, self.shift[1]], [0.0, 0.0, 1.0]])
        return RoiLocation(name, moved, self.planted_confidence, "sift", transform, 6, 10)


# The block moves from (20, 30) to (70, 40): a true fit shifts the box by (50, 10).
MOVED = [(70, 40, ORANGE)]


@pytest.mark.parametrize("confidence", [0.3, 0.6])
def test_a_low_confidence_sift_fit_the_template_confirms_is_kept(confidence: float) -> None:
    rgb, valid = _scene(MOVED)
    found = _PlantedSift((51.0, 10.0), confidence).relocate(_spec(), rgb, valid)["peg"]
    assert found.method == "sift" and found.confidence == confidence
    assert np.allclose(found.box.center(), [70 + 7 + 1, 40 + 12])


def test_a_low_confidence_sift_fit_the_template_contradicts_falls_through_to_the_template() -> None:
    rgb, valid = _scene(MOVED)
    # 8 px off: within the block's own size, so the box would still hold its pixels.
    found = _PlantedSift((58.0, 10.0), 0.6).relocate(_spec(), rgb, valid)["peg"]
    assert found.method == "template" and found.confidence >= RelocationConfig().template_min_score
    assert np.allclose(found.box.center(), [70 + 7, 40 + 12], atol=1.5)


def test_a_contradicted_sift_fit_without_a_good_template_fails_loudly() -> None:
    # The block is now blue: the template finds nothing good, so neither estimate stands.
    rgb, valid = _scene([(70, 40, BLUE)])
    with pytest.raises(RelocationError) as info:
        _PlantedSift((58.0, 10.0), 0.6).relocate(_spec(), rgb, valid)
    assert info.value.roi == "peg"


def test_a_confident_sift_fit_is_not_second_guessed() -> None:
    rgb, valid = _scene(MOVED)
    found = _PlantedSift((58.0, 10.0), 0.9).relocate(_spec(), rgb, valid)["peg"]
    assert found.method == "sift" and np.allclose(found.box.center(), [70 + 7 + 8, 40 + 12])


@pytest.mark.parametrize("seed", [3, 5])
def test_peg_insert_fixture_stands_out_where_its_template_cannot_score_high(peg_insert, seed: int) -> None:
    # The fixture's yaw shows other faces than the reference: its best match scores only ~0.7, but
    # nothing else in the frame comes within 0.4 of it.
    from flora.flow.generator import FlowConfig, FlowGenerator

    spec, env, frame = peg_insert
    obs, masks, truth = frame(seed)
    k = env.camera_intrinsics()
    fixture = FlowGenerator(spec, FlowConfig()).relocate(obs["rgb"], obs["depth"], k)["fixture"]
    cfg = RelocationConfig()
    assert fixture.method == "template"
    assert cfg.template_distinct_score <= fixture.confidence < cfg.template_min_score
    err_px = float(np.linalg.norm(fixture.box.center() - truth["fixture"].center()))
    err_m = err_px * float(np.median(obs["depth"][masks["fixture"]])) / k.fx
    assert err_m < 0.02, f"fixture box centre {err_px:.1f} px ({100 * err_m:.1f} cm) from the truth"


def test_a_weak_match_counts_only_when_it_stands_out() -> None:
    # The same block, darker: its correlation with the reference drops below the strong rule.
    dim = tuple(0.9 * c for c in ORANGE)
    strict = RelocationConfig(template_distinct_score=1.0)
    lone, valid = _scene([(70, 40, dim)])
    with pytest.raises(RelocationError):
        SiftRelocator(strict).relocate(_spec(), lone, valid)
    found = SiftRelocator().relocate(_spec(), lone, valid)["peg"]
    assert found.method == "template" and found.confidence < RelocationConfig().template_min_score
    assert np.allclose(found.box.center(), [70 + 7, 40 + 12], atol=3.0)  # on the 14x24 block (a smaller scale fits)
    # Two such blocks: neither stands out, so the weak match does not count.
    twins, valid = _scene([(70, 40, dim), (20, 60, dim)])
    with pytest.raises(RelocationError, match="beats the next by"):
        SiftRelocator().relocate(_spec(), twins, valid)
