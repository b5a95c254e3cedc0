"""RoI specs: the file round trip, the checks that reject bad specs, and who owns overlapping pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.flow.roi import Anchor, Box, RoiSpec, RoiSpecError, pixel_owner
from tests.unit.flow.scene import two_object_scene


def test_round_trip_keeps_everything(tmp_path: Path) -> None:
    scene = two_object_scene()
    rgb, depth = scene.render()
    labels = np.zeros(depth.shape, np.uint8)
    labels[40:80, 30:70] = 1
    spec = RoiSpec.make(
        rgb,
        {"target": [27, 37, 46, 46], "object": "107,67,42,42"},
        origin="target",
        x_toward="object:bottom",
        task="synthetic",
        moves_with={"object": "target"},
        depth=depth,
        labels=labels,
        snap_x="short",
        fixed=["target"],
    )
    loaded = RoiSpec.load(spec.save(tmp_path / "s.roi.yaml"))
    assert loaded.names == ("target", "object")
    assert loaded.boxes["object"] == Box(107, 67, 42, 42)
    assert np.array_equal(loaded.reference_image, rgb)
    assert np.allclose(loaded.reference_depth, depth, atol=5e-4)  # stored in millimetres
    assert np.array_equal(loaded.reference_labels, labels)
    assert loaded.frame.origin == Anchor("target", "top") and loaded.frame.x_toward == Anchor("object", "bottom")
    assert loaded.frame.snap_x == "short" and loaded.moves_with == {"object": "target"} and loaded.task == "synthetic"
    assert loaded.fixed == ("target",)
    # The part a person edits is plain YAML at the top of the file.
    text = (tmp_path / "s.roi.yaml").read_text()
    assert text.index("rois:") < text.index("reference_image:")


@pytest.mark.parametrize(
    ("boxes", "origin", "message"),
    [
        ({"a": [0, 0, 0, 5]}, "a", "no area"),
        ({"a": [500, 500, 5, 5]}, "a", "outside"),
        ({"a": [0, 0, 5, 5]}, "b", "not one of the RoIs"),
        ({"a": [0, 0, 5]}, "a", "4 numbers"),
    ],
)
def test_bad_specs_are_rejected(boxes: dict, origin: str, message: str) -> None:
    image = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(RoiSpecError, match=message):
        RoiSpec.make(image, boxes, origin=origin, x_toward="a:bottom")


def test_fixed_rois_must_be_rois_and_flags_booleans(tmp_path: Path) -> None:
    image = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(RoiSpecError, match=r"fixed RoIs \['b'\] are not among"):
        RoiSpec.make(image, {"a": [0, 0, 5, 5]}, origin="a", x_toward="a:bottom", fixed=["b"])
    path = RoiSpec.make(image, {"a": [0, 0, 5, 5]}, origin="a", x_toward="a:bottom").save(tmp_path / "s.roi.yaml")
    path.write_text(path.read_text().replace("box: [", "fixed: 'yes'\n  box: [", 1))
    with pytest.raises(RoiSpecError, match="'fixed' must be true or false"):
        RoiSpec.load(path)


def test_bad_files_name_themselves(tmp_path: Path) -> None:
    with pytest.raises(RoiSpecError, match="no such RoI spec"):
        RoiSpec.load(tmp_path / "missing.roi.yaml")
    bad = tmp_path / "bad.roi.yaml"
    bad.write_text("rois: [1, 2]\nframe: {}\nreference_image: x.png\n")
    with pytest.raises(RoiSpecError, match=r"bad\.roi\.yaml"):
        RoiSpec.load(bad)


def test_smallest_box_owns_overlap() -> None:
    names, owner = pixel_owner({"big": Box(0, 0, 10, 10), "small": Box(2, 2, 3, 3)}, 12, 12)
    assert names == ("big", "small")
    assert owner[3, 3] == 1 and owner[8, 8] == 0 and owner[11, 11] == -1
