"""Relocation: SIFT + RANSAC finds a moved, turned, rescaled patch; a scene that does not match raises."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from flora.flow.relocate import RelocationError, SiftRelocator
from flora.flow.roi import Box, RoiSpec
from tests.unit.flow.scene import texture

H, W = 240, 320
PATCH = Box(60, 50, 80, 70)


def _reference() -> tuple[np.ndarray, RoiSpec]:
    background = (texture((H, W), seed=11, blur=3.0) // 3 + 80).astype(np.uint8)  # dull, different texture
    image = background.copy()
    image[50:120, 60:140] = texture((70, 80), seed=5, blur=1.2)
    spec = RoiSpec.make(image, {"patch": PATCH, "corner": Box(10, 180, 60, 50)}, origin="patch", x_toward="corner")
    return image, spec


def _moved(image: np.ndarray, angle: float, scale: float, shift: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The image with the patch carried by a similarity (about the patch centre), and that 3x3 map."""
    centre = PATCH.center()
    m = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), angle, scale)
    m[:, 2] += shift
    background = (texture((H, W), seed=11, blur=3.0) // 3 + 80).astype(np.uint8)
    patch_only = np.zeros_like(image)
    patch_only[50:120, 60:140] = image[50:120, 60:140]
    mask = np.zeros((H, W), np.uint8)
    mask[50:120, 60:140] = 1
    warped = cv2.warpAffine(patch_only, m, (W, H), flags=cv2.INTER_LINEAR)
    warped_mask = cv2.warpAffine(mask, m, (W, H), flags=cv2.INTER_NEAREST).astype(bool)
    out = background.copy()
    out[warped_mask] = warped[warped_mask]
    return out, np.vstack([m, [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    ("angle", "scale", "shift"),
    [(0.0, 1.0, (70.0, 40.0)), (35.0, 1.0, (90.0, 20.0)), (-20.0, 1.3, (40.0, 60.0)), (10.0, 0.8, (120.0, 5.0))],
)
def test_sift_finds_the_moved_patch(angle: float, scale: float, shift: tuple[float, float]) -> None:
    image, spec = _reference()
    spec = RoiSpec.make(image, {"patch": PATCH}, origin="patch", x_toward="patch:bottom")
    frame, truth = _moved(image, angle, scale, shift)
    loc = SiftRelocator().relocate(spec, frame)["patch"]
    assert loc.method == "sift" and loc.confidence >= 0.5
    expected = Box.from_points(cv2.perspectiveTransform(PATCH.corners()[None], truth)[0])
    for got, want in zip(
        (loc.box.x, loc.box.y, loc.box.w, loc.box.h), (expected.x, expected.y, expected.w, expected.h), strict=True
    ):
        assert got == pytest.approx(want, abs=2.0)
    # The fitted transform is the true one (corners within a pixel).
    corners = cv2.perspectiveTransform(PATCH.corners()[None], loc.transform)[0]
    assert np.abs(corners - cv2.perspectiveTransform(PATCH.corners()[None], truth)[0]).max() < 1.5


def test_a_scene_that_does_not_match_fails_loudly() -> None:
    image, spec = _reference()
    spec = RoiSpec.make(image, {"patch": PATCH}, origin="patch", x_toward="patch:bottom")
    other = texture((H, W), seed=99, blur=1.2)  # textured everywhere, but nothing like the patch
    with pytest.raises(RelocationError) as info:
        SiftRelocator().relocate(spec, other)
    assert info.value.roi == "patch" and info.value.score < 0.8
    assert "'patch'" in str(info.value) and "score" in str(info.value)


def test_a_box_over_nothing_above_the_table_fails() -> None:
    image, spec = _reference()
    spec = RoiSpec.make(image, {"patch": PATCH}, origin="patch", x_toward="patch:bottom")
    nothing_above = np.zeros((H, W), bool)  # the depth says the whole frame is table
    with pytest.raises(RelocationError, match="patch"):
        SiftRelocator().relocate(spec, image, valid=nothing_above)


def test_attached_roi_moves_with_its_parent() -> None:
    image, _ = _reference()
    # "spot" is a featureless grey square painted inside the textured patch: no features of its own.
    image[70:85, 90:105] = 128
    spec = RoiSpec.make(
        image,
        {"patch": PATCH, "spot": Box(90, 70, 15, 15)},
        origin="patch",
        x_toward="spot",
        moves_with={"spot": "patch"},
    )
    frame, _ = _moved(image, 0.0, 1.0, (50.0, 30.0))
    found = SiftRelocator().relocate(spec, frame)
    assert found["spot"].method == "moves_with:patch"
    assert found["spot"].box.x == pytest.approx(140.0, abs=1.5) and found["spot"].box.y == pytest.approx(100.0, abs=1.5)
