"""Task variants by name: the training distribution (``default``) and the paper's OOD shifts.

The paper (section VI, "Position OOD, Viewpoint OOD, Object OOD") evaluates a trained reward on
the same task with the object moved beyond the training range (5x5 cm and 10x10 cm), the camera
moved by about 45 degrees, and two new object instances (different colours, textures and scale,
same mechanism). A ``Variant`` states those knobs; each task interprets them for its objects.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Variant:
    """One named distribution of episodes of a task."""

    name: str
    description: str
    # Metres beyond the edge of the training range the objects are placed, along both x and y
    # (the direction, per axis, drawn per seed); 0 samples inside the training range.
    position_shift: float = 0.0
    # Degrees the camera is moved around the vertical axis through the workspace centre.
    camera_azimuth_offset_deg: float = 0.0
    # Uniform scale of the task objects (mechanism, joint limits and thresholds unchanged).
    object_scale: float = 1.0
    # Which colour/texture set the task's objects wear (each task defines all of them).
    palette: str = "default"


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("default", "training distribution"),
        Variant("position1", "objects 5 cm beyond the training range in x and y", position_shift=0.05),
        Variant("position2", "objects 10 cm beyond the training range in x and y", position_shift=0.10),
        Variant("view1", "camera moved 45 degrees around the workspace", camera_azimuth_offset_deg=45.0),
        Variant(
            "object1",
            "new object instance: other colours and textures, 85% scale",
            object_scale=0.85,
            palette="object1",
        ),
        Variant(
            "object2",
            "new object instance: other colours and textures, 115% scale",
            object_scale=1.15,
            palette="object2",
        ),
    )
}


def get_variant(name: str) -> Variant:
    """The variant called ``name``; a ValueError lists the known names otherwise."""
    try:
        return VARIANTS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown variant {name!r}; known variants: {', '.join(VARIANTS)}") from None
