"""RoI spec: one reference image of a task class and the named boxes to track in it.

A spec is one YAML file (``*.roi.yaml``): the reference colour image (PNG, base64-embedded so the
file travels alone), the boxes ``x, y, w, h`` in pixels of that image, and which RoIs anchor the
canonical object-centric frame (see :mod:`flora.flow.canonical`). Optional: the aligned reference
depth (relocation then ignores the table around each object), per-object pixel labels (seeding
then lands on the object, not on whatever else its box holds), ``moves_with`` links and
``fixed: true`` on RoIs that never move during an episode. Every
episode relocates the boxes in its first frame (:mod:`flora.flow.relocate`), so one spec serves
every episode of the task — from the same camera view; after moving the camera, make a new one.

Making a spec for a real setup (about a minute)
-----------------------------------------------
1. Put the objects in a typical start configuration with the gripper at its home pose and grab one
   frame: ``flora roi grab --bag demo.mcap --out ref.png --depth-out ref_depth.png`` takes the
   first colour image (and its aligned depth) of a recorded bag; any PNG from the same camera
   works too (the depth is optional but helps relocation).
2. Open ``ref.png`` in any viewer that shows pixel coordinates (GIMP, ``feh``, an IDE) and note one
   tight box per RoI: its top-left corner ``x, y`` and its size ``w, h``. Name them after what
   they are (``gripper``, ``handle``/``peg``/``bulb``, ``box``/``fixture``/``socket``, ...); a box
   should hug its object — background inside a box costs features, not correctness (points on the
   table plane are never tracked).
3. Write the spec, naming the RoI whose top surface becomes the frame origin and the RoI that
   fixes the frame's x direction (both static at t = 0 and a few centimetres apart or more; a
   target or base as origin and the manipulated object as ``--x-toward`` is the usual choice; for
   a box-like origin add ``--snap-x short|long|edge`` to align x with its sides). A small part
   fixed to a bigger one (a handle on a lid) is relocated with it: ``--moves-with handle=box``. An
   RoI that never moves during an episode (a fixture bolted to the table) can be declared
   ``--fixed fixture``: the flow then keeps its t = 0 position, which an arm passing in front of it
   cannot carry away::

       flora roi make --image ref.png --depth ref_depth.png --task box_open --out box_open.roi.yaml \\
           --box gripper=52,0,71,61 --box handle=87,81,31,32 --box box=72,81,83,81 \\
           --origin box --x-toward handle --snap-x short --moves-with handle=box

4. Check it: ``flora roi show --spec box_open.roi.yaml --out check.png`` draws the boxes; with
   ``--image another_frame.png --depth its_depth.png`` it relocates them there first and prints
   each RoI's method and confidence.

For the simulated tasks, ``flora roi from-sim --task T --out PATH`` builds the spec from the sim's
reference frame (seed 0, default variant) with boxes, labels and depth from the renderer.

Where boxes overlap (and no labels say otherwise), a pixel belongs to the smallest box containing
it, so a handle boxed inside a lid's box is the handle's, not the lid's.
"""

from __future__ import annotations

import base64
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
import yaml

FORMAT = "flora-roi-spec/1"
ANCHOR_KINDS = ("top", "bottom", "all")


class RoiSpecError(ValueError):
    """A spec file or spec value that is malformed; the message names the file or field."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in pixels: top-left corner ``(x, y)``, size ``(w, h)``."""

    x: float
    y: float
    w: float
    h: float

    def __post_init__(self) -> None:
        values = (self.x, self.y, self.w, self.h)
        if not all(np.isfinite(v) for v in values):
            raise RoiSpecError(f"box {values} has non-finite values")
        if self.w <= 0 or self.h <= 0:
            raise RoiSpecError(f"box {values} has no area (w and h must be > 0)")

    @property
    def area(self) -> float:
        return self.w * self.h

    def corners(self) -> np.ndarray:
        """(4, 2) corners (u, v), clockwise from the top left."""
        x0, y0, x1, y1 = self.x, self.y, self.x + self.w, self.y + self.h
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)

    def center(self) -> np.ndarray:
        return np.array([self.x + self.w / 2.0, self.y + self.h / 2.0])

    def clipped(self, width: int, height: int) -> Box | None:
        """The part of the box inside a ``width`` x ``height`` image, or None when there is none."""
        x0, y0 = max(self.x, 0.0), max(self.y, 0.0)
        x1, y1 = min(self.x + self.w, float(width)), min(self.y + self.h, float(height))
        if x1 - x0 < 1.0 or y1 - y0 < 1.0:
            return None
        return Box(x0, y0, x1 - x0, y1 - y0)

    def expanded(self, margin: float) -> Box:
        return Box(self.x - margin, self.y - margin, self.w + 2 * margin, self.h + 2 * margin)

    def contains(self, uv: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the points ``(N, 2)`` lie inside the box."""
        uv = np.atleast_2d(uv)
        return (uv[:, 0] >= self.x) & (uv[:, 0] < self.x + self.w) & (uv[:, 1] >= self.y) & (uv[:, 1] < self.y + self.h)

    @classmethod
    def from_points(cls, uv: np.ndarray, margin: float = 0.0) -> Box:
        """The bounding box of ``(N, 2)`` pixel positions, grown by ``margin`` on each side."""
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        lo, hi = uv.min(axis=0) - margin, uv.max(axis=0) + margin
        return cls(float(lo[0]), float(lo[1]), float(max(hi[0] - lo[0], 1.0)), float(max(hi[1] - lo[1], 1.0)))

    @classmethod
    def parse(cls, value: Any) -> Box:
        """From ``[x, y, w, h]``, ``"x,y,w,h"`` or ``{"x":.., "y":.., "w":.., "h":..}``."""
        if isinstance(value, Box):
            return value
        try:
            if isinstance(value, str):
                value = [float(v) for v in value.split(",")]
            if isinstance(value, Mapping):
                value = [value["x"], value["y"], value["w"], value["h"]]
            numbers = [float(v) for v in value]
        except (TypeError, ValueError, KeyError) as exc:
            raise RoiSpecError(f"a box is x, y, w, h (4 numbers); got {value!r}") from exc
        if len(numbers) != 4:
            raise RoiSpecError(f"a box is x, y, w, h (4 numbers); got {len(numbers)}: {value!r}")
        return cls(*numbers)

    def as_list(self) -> list[float]:
        return [round(float(v), 2) for v in (self.x, self.y, self.w, self.h)]


@dataclass(frozen=True)
class Anchor:
    """Where an RoI pins the canonical frame: the centre of its ``top`` surface (the default),
    its ``bottom`` band (e.g. a gripper's fingertips) or of ``all`` its points, in the table plane."""

    roi: str
    kind: str = "top"

    def __post_init__(self) -> None:
        if self.kind not in ANCHOR_KINDS:
            raise RoiSpecError(f"anchor kind {self.kind!r} for RoI {self.roi!r}: must be one of {ANCHOR_KINDS}")

    @classmethod
    def parse(cls, value: Any) -> Anchor:
        if isinstance(value, str):
            name, _, kind = value.partition(":")
            return cls(name, kind or "top")
        if isinstance(value, Mapping) and "roi" in value:
            return cls(str(value["roi"]), str(value.get("anchor", "top")))
        raise RoiSpecError(f"an anchor is 'roi' or 'roi:top|bottom|all' or {{roi:, anchor:}}; got {value!r}")

    def as_dict(self) -> dict[str, str]:
        return {"roi": self.roi, "anchor": self.kind}


@dataclass(frozen=True)
class FrameSpec:
    """Which RoIs define the canonical frame at t = 0: ``origin`` and the ``x_toward`` direction."""

    origin: Anchor
    x_toward: Anchor
    # Align x with the origin's top face (see flora.flow.canonical): "edge" — the edge direction
    # nearest the x_toward direction; "short"/"long" — the short/long side, signed toward x_toward;
    # "" — x is the x_toward direction itself.
    snap_x: str = ""

    SNAP_MODES: ClassVar[tuple[str, ...]] = ("", "edge", "short", "long")

    def __post_init__(self) -> None:
        snap = {True: "edge", False: ""}.get(self.snap_x, self.snap_x) if isinstance(self.snap_x, bool) else self.snap_x
        if snap not in self.SNAP_MODES:
            raise RoiSpecError(f"snap_x must be one of {self.SNAP_MODES[1:]} (or empty); got {self.snap_x!r}")
        object.__setattr__(self, "snap_x", snap)
        if self.origin.roi == self.x_toward.roi and self.origin.kind == self.x_toward.kind:
            raise RoiSpecError(f"frame origin and x_toward are the same anchor ({self.origin.roi!r})")


@dataclass(frozen=True)
class RoiSpec:
    """The RoIs of one task class: a reference image and named boxes in it.

    ``names`` fixes the order of RoIs in every flow built from this spec. ``moves_with`` maps an
    RoI to another that it is attached to at the start of an episode (a handle to its box): when
    the RoI's own features cannot relocate it, it is carried by the other's transform.
    ``reference_depth`` (aligned to the image, metres, NaN for no reading) is optional; with it,
    relocation ignores the table around each object in the reference image. ``reference_labels``
    (H, W uint8, 0 = no RoI, i + 1 = the i-th RoI) is optional too: the pixels of each object
    inside its box (``from-sim`` writes them from the segmentation); relocation carries them into
    the new frame, so keypoints land on the object rather than on whatever else the box holds.
    ``fixed`` names RoIs that never move during an episode (a fixture bolted to the table, a
    socket): the flow keeps their t = 0 points and centre, so an arm passing in front of one cannot
    carry it away (:mod:`flora.flow.generator`); their visibility is still tracked.
    """

    task: str
    reference_image: np.ndarray  # (H, W, 3) uint8 RGB
    boxes: Mapping[str, Box]
    frame: FrameSpec
    notes: str = ""
    moves_with: Mapping[str, str] = field(default_factory=dict)
    reference_depth: np.ndarray | None = None
    reference_labels: np.ndarray | None = None
    fixed: tuple[str, ...] = ()
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        image = np.asarray(self.reference_image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise RoiSpecError(f"reference image must be (H, W, 3) uint8 RGB; got {image.shape} {image.dtype}")
        if not self.boxes:
            raise RoiSpecError("a RoI spec needs at least one box")
        boxes = {str(k): Box.parse(v) for k, v in self.boxes.items()}
        h, w = image.shape[:2]
        for name, box in boxes.items():
            if not name or not name.replace("_", "").isalnum():
                raise RoiSpecError(f"RoI name {name!r}: use letters, digits and underscores")
            if box.clipped(w, h) is None:
                raise RoiSpecError(f"RoI {name!r} box {box.as_list()} lies outside the {w}x{h} reference image")
        for anchor in (self.frame.origin, self.frame.x_toward):
            if anchor.roi not in boxes:
                raise RoiSpecError(f"frame anchor {anchor.roi!r} is not one of the RoIs {sorted(boxes)}")
        moves_with = {str(k): str(v) for k, v in self.moves_with.items()}
        for child, parent in moves_with.items():
            if child not in boxes or parent not in boxes or child == parent:
                raise RoiSpecError(
                    f"moves_with {child!r} -> {parent!r}: both must be different RoIs of {sorted(boxes)}"
                )
            if moves_with.get(parent) is not None:
                raise RoiSpecError(
                    f"moves_with chains are not allowed ({child!r} -> {parent!r} -> "
                    f"{moves_with[parent]!r}); attach {child!r} to {moves_with[parent]!r}"
                )
        fixed = tuple(str(n) for n in self.fixed)
        unknown = [n for n in fixed if n not in boxes]
        if unknown:
            raise RoiSpecError(f"fixed RoIs {unknown} are not among the RoIs {sorted(boxes)}")
        depth = self.reference_depth
        if depth is not None:
            depth = np.asarray(depth, dtype=np.float32)
            if depth.shape != image.shape[:2]:
                raise RoiSpecError(f"reference depth is {depth.shape} but the image is {image.shape[:2]}")
        labels = self.reference_labels
        if labels is not None:
            labels = np.asarray(labels)
            if labels.shape != image.shape[:2] or labels.dtype != np.uint8:
                raise RoiSpecError(
                    f"reference labels must be {image.shape[:2]} uint8; got {labels.shape} {labels.dtype}"
                )
            if int(labels.max(initial=0)) > len(boxes):
                raise RoiSpecError(f"reference labels go up to {int(labels.max())} but there are {len(boxes)} RoIs")
        object.__setattr__(self, "reference_labels", labels)
        object.__setattr__(self, "reference_image", image)
        object.__setattr__(self, "reference_depth", depth)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "moves_with", moves_with)
        object.__setattr__(self, "fixed", tuple(n for n in boxes if n in fixed))  # in flow order
        object.__setattr__(self, "names", tuple(boxes))

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the reference image."""
        return int(self.reference_image.shape[1]), int(self.reference_image.shape[0])

    def reference_foreground(self) -> np.ndarray | None:
        """(H, W) bool: reference pixels above the table, or None without a reference depth."""
        if self.reference_depth is None:
            return None
        from flora.flow.camera import support_foreground

        return support_foreground(self.reference_depth)

    def reference_mask(self, name: str) -> np.ndarray | None:
        """(H, W) bool: the pixels of RoI ``name`` in the reference image, when the spec has labels."""
        if self.reference_labels is None:
            return None
        return self.reference_labels == self.names.index(name) + 1

    # --- files ---------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        w, h = self.image_size
        rois = []
        for n in self.names:
            entry: dict[str, Any] = {"name": n, "box": self.boxes[n].as_list()}
            if n in self.moves_with:
                entry["moves_with"] = self.moves_with[n]
            if n in self.fixed:
                entry["fixed"] = True
            rois.append(entry)
        out: dict[str, Any] = {
            "format": FORMAT,
            "task": self.task,
            "image": {"width": w, "height": h},
            "rois": rois,
            "frame": {
                "origin": self.frame.origin.as_dict(),
                "x_toward": self.frame.x_toward.as_dict(),
                "snap_x": self.frame.snap_x,
            },
            "notes": self.notes,
            "reference_image": {"encoding": "png-base64", "data": _png_base64(self.reference_image[..., ::-1])},
        }
        if self.reference_depth is not None:
            mm = np.where(np.isfinite(self.reference_depth), np.round(self.reference_depth * 1000.0), 0)
            out["reference_depth"] = {
                "encoding": "png16-mm-base64",
                "data": _png_base64(np.clip(mm, 0, 65535).astype(np.uint16)),
            }
        if self.reference_labels is not None:
            out["reference_labels"] = {"encoding": "png-base64", "data": _png_base64(self.reference_labels)}
        return out

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # The images go last so the part a person edits stays at the top of the file.
        path.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False, width=1_000_000, default_flow_style=None))
        return path

    @classmethod
    def load(cls, path: str | Path) -> RoiSpec:
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text())
        except FileNotFoundError:
            raise RoiSpecError(f"{path}: no such RoI spec file") from None
        except yaml.YAMLError as exc:
            raise RoiSpecError(f"{path}: not valid YAML ({exc})") from None
        try:
            return cls.from_dict(raw, base_dir=path.parent)
        except RoiSpecError as exc:
            raise RoiSpecError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, raw: Any, base_dir: str | Path = ".") -> RoiSpec:
        if not isinstance(raw, Mapping):
            raise RoiSpecError("a RoI spec is a mapping with 'rois', 'frame' and 'reference_image'")
        if raw.get("format", FORMAT) != FORMAT:
            raise RoiSpecError(f"unknown spec format {raw.get('format')!r} (this reader knows {FORMAT})")
        for key in ("rois", "frame", "reference_image"):
            if key not in raw:
                raise RoiSpecError(f"missing key {key!r}")
        rois = raw["rois"]
        if not isinstance(rois, list) or not all(isinstance(r, Mapping) and "name" in r and "box" in r for r in rois):
            raise RoiSpecError("'rois' must be a list of {name: ..., box: [x, y, w, h]}")
        names = [str(r["name"]) for r in rois]
        if len(set(names)) != len(names):
            raise RoiSpecError(f"duplicate RoI names in {names}")
        frame_raw = raw["frame"]
        if not isinstance(frame_raw, Mapping) or "origin" not in frame_raw or "x_toward" not in frame_raw:
            raise RoiSpecError("'frame' needs 'origin' and 'x_toward'")
        frame = FrameSpec(
            Anchor.parse(frame_raw["origin"]), Anchor.parse(frame_raw["x_toward"]), frame_raw.get("snap_x") or ""
        )
        image = _read_image(raw["reference_image"], Path(base_dir))
        expected = raw.get("image")
        if isinstance(expected, Mapping) and (
            int(expected.get("width", image.shape[1])) != image.shape[1]
            or int(expected.get("height", image.shape[0])) != image.shape[0]
        ):
            raise RoiSpecError(f"'image' says {expected} but the reference image is {image.shape[1]}x{image.shape[0]}")
        depth = _read_depth(raw["reference_depth"], Path(base_dir)) if raw.get("reference_depth") else None
        labels = None
        if raw.get("reference_labels"):
            labels = _decode_png(raw["reference_labels"], "png-base64", cv2.IMREAD_UNCHANGED)
            if labels.ndim != 2 or labels.dtype != np.uint8:
                raise RoiSpecError("reference labels must be a single-channel 8-bit PNG")
        return cls(
            task=str(raw.get("task", "")),
            reference_image=image,
            boxes={str(r["name"]): Box.parse(r["box"]) for r in rois},
            frame=frame,
            notes=str(raw.get("notes", "") or ""),
            moves_with={str(r["name"]): str(r["moves_with"]) for r in rois if r.get("moves_with")},
            reference_depth=depth,
            reference_labels=labels,
            fixed=tuple(str(r["name"]) for r in rois if _flag(r.get("fixed", False), f"RoI {r['name']!r} 'fixed'")),
        )

    @classmethod
    def make(
        cls,
        image: np.ndarray,
        boxes: Mapping[str, Any] | Iterable[tuple[str, Any]],
        origin: str,
        x_toward: str,
        task: str = "",
        notes: str = "",
        moves_with: Mapping[str, str] | None = None,
        depth: np.ndarray | None = None,
        labels: np.ndarray | None = None,
        snap_x: str = "",
        fixed: Iterable[str] = (),
    ) -> RoiSpec:
        """A spec from an RGB image and boxes; anchors as ``"roi"`` or ``"roi:top|bottom|all"``."""
        items = boxes.items() if isinstance(boxes, Mapping) else boxes
        return cls(
            task=task,
            reference_image=image,
            boxes={n: Box.parse(b) for n, b in items},
            frame=FrameSpec(Anchor.parse(origin), Anchor.parse(x_toward), snap_x),
            notes=notes,
            moves_with=dict(moves_with or {}),
            reference_depth=depth,
            reference_labels=labels,
            fixed=tuple(fixed),
        )


def _flag(value: Any, what: str) -> bool:
    if not isinstance(value, bool):
        raise RoiSpecError(f"{what} must be true or false, got {value!r}")
    return value


def _png_base64(image: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise RoiSpecError("could not encode an image of the spec as PNG")
    return base64.b64encode(png.tobytes()).decode("ascii")


def _decode_png(value: Any, encoding: str, flags: int) -> np.ndarray:
    if not isinstance(value, Mapping) or value.get("encoding") != encoding or "data" not in value:
        raise RoiSpecError(f"an embedded image must be {{encoding: {encoding}, data: ...}}")
    try:
        data = np.frombuffer(base64.b64decode(value["data"], validate=True), dtype=np.uint8)
    except (ValueError, TypeError) as exc:
        raise RoiSpecError(f"embedded image data is not base64 ({exc})") from None
    image = cv2.imdecode(data, flags)
    if image is None:
        raise RoiSpecError("embedded image data is not a PNG")
    return image


def _read_depth(value: Any, base_dir: Path) -> np.ndarray:
    """A spec's reference depth: a 16-bit PNG in millimetres (0 = no reading), embedded or a path."""
    if isinstance(value, str):
        mm = cv2.imread(str(base_dir / value), cv2.IMREAD_UNCHANGED)
        if mm is None:
            raise RoiSpecError(f"reference depth {base_dir / value} cannot be read")
    else:
        mm = _decode_png(value, "png16-mm-base64", cv2.IMREAD_UNCHANGED)
    if mm.ndim != 2 or mm.dtype != np.uint16:
        raise RoiSpecError(
            f"reference depth must be a single-channel 16-bit PNG (millimetres); got {mm.shape} {mm.dtype}"
        )
    depth = mm.astype(np.float32) / 1000.0
    depth[mm == 0] = np.nan
    return depth


def _read_image(value: Any, base_dir: Path) -> np.ndarray:
    """The reference image of a spec: embedded base64 PNG, or a path relative to the spec file."""
    if isinstance(value, str):
        image_path = base_dir / value
        bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RoiSpecError(f"reference image {image_path} cannot be read")
    else:
        bgr = _decode_png(value, "png-base64", cv2.IMREAD_COLOR)
    return np.ascontiguousarray(bgr[..., ::-1])


def pixel_owner(boxes: Mapping[str, Box], width: int, height: int) -> tuple[tuple[str, ...], np.ndarray]:
    """Per-pixel owner index into the returned names (-1: no box): the smallest box containing it."""
    names = tuple(boxes)
    owner = np.full((height, width), -1, dtype=np.int32)
    # Paint largest first so smaller boxes end on top.
    for i in sorted(range(len(names)), key=lambda k: -boxes[names[k]].area):
        b = boxes[names[i]].clipped(width, height)
        if b is None:
            continue
        x0, y0 = int(np.floor(b.x)), int(np.floor(b.y))
        x1, y1 = int(np.ceil(b.x + b.w)), int(np.ceil(b.y + b.h))
        owner[y0:y1, x0:x1] = i
    return names, owner
