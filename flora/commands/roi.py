"""``flora roi``: make, check and inspect RoI specs (the reference image and boxes of a task).

How to make a spec by hand is in :mod:`flora.flow.roi`; in short: ``flora roi grab`` a frame,
read the boxes off it in any image viewer, ``flora roi make``, ``flora roi show`` to check.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "roi",
        help="make and check RoI specs (reference image + named boxes)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="roi_command", required=True, metavar="ROI_COMMAND")

    sim = commands.add_parser(
        "from-sim",
        help="the spec of a simulated task, from its reference frame",
        description="Render the sim task's reference frame (seed 0 of the default variant "
        "unless told otherwise) and write its RoI spec: boxes, per-object pixel labels and "
        "depth from the renderer, and the task's canonical-frame anchors.",
    )
    sim.add_argument("--task", required=True, help="box_open, peg_insert or bulb_unscrew")
    sim.add_argument("--out", type=Path, required=True, help="spec file to write (*.roi.yaml)")
    sim.add_argument("--image-size", type=int, default=224, help="camera image side in pixels (default 224)")
    sim.add_argument("--seed", type=int, default=0, help="episode seed of the reference frame (default 0)")
    sim.add_argument("--variant", default="default", help="variant of the reference frame (default: default)")
    sim.set_defaults(run=run_from_sim)

    make = commands.add_parser(
        "make",
        help="a spec from an image and boxes you read off it",
        description="Write a spec from a reference colour image and one --box per RoI.",
    )
    make.add_argument("--image", type=Path, required=True, help="reference colour image (PNG/JPEG)")
    make.add_argument(
        "--depth",
        type=Path,
        default=None,
        help="optional aligned depth of the image: 16-bit PNG in millimetres (0 = no reading)",
    )
    make.add_argument(
        "--box",
        action="append",
        required=True,
        metavar="NAME=X,Y,W,H",
        help="one RoI: name and box in pixels (top-left x, y, width, height); repeat per RoI",
    )
    make.add_argument(
        "--origin",
        required=True,
        metavar="ROI[:top|bottom|all]",
        help="RoI whose top surface (by default) is the canonical frame's origin",
    )
    make.add_argument(
        "--x-toward",
        required=True,
        metavar="ROI[:top|bottom|all]",
        help="RoI that fixes the frame's x direction (from the origin toward it)",
    )
    make.add_argument(
        "--snap-x",
        choices=("edge", "short", "long"),
        default="",
        help="align x with a side of the origin's top face (box-like origins): the edge nearest the "
        "--x-toward direction, or the short/long side signed toward it",
    )
    make.add_argument(
        "--moves-with",
        action="append",
        default=[],
        metavar="CHILD=PARENT",
        help="CHILD is attached to PARENT at the start of an episode (e.g. handle=box)",
    )
    make.add_argument(
        "--fixed",
        action="append",
        default=[],
        metavar="ROI",
        help="ROI never moves during an episode (a fixture, a socket): the flow keeps its t = 0 position",
    )
    make.add_argument("--task", default="", help="task name recorded in the spec")
    make.add_argument("--out", type=Path, required=True, help="spec file to write (*.roi.yaml)")
    make.set_defaults(run=run_make)

    grab = commands.add_parser("grab", help="the first colour (and depth) frame of a bag, as PNG files")
    grab.add_argument("--bag", type=Path, required=True, help="MCAP bag with RealSense-style camera topics")
    grab.add_argument("--out", type=Path, required=True, help="colour PNG to write")
    grab.add_argument("--depth-out", type=Path, default=None, help="also write the aligned depth (16-bit PNG, mm)")
    grab.add_argument("--index", type=int, default=0, help="which colour frame (default 0: the first)")
    grab.set_defaults(run=run_grab)

    show = commands.add_parser("show", help="draw a spec's boxes; relocate them onto another image first")
    show.add_argument("--spec", type=Path, required=True, help="RoI spec file")
    show.add_argument("--out", type=Path, required=True, help="PNG to write with the boxes drawn")
    show.add_argument("--image", type=Path, default=None, help="relocate the boxes onto this colour image")
    show.add_argument(
        "--depth", type=Path, default=None, help="its aligned depth (16-bit PNG, mm): relocation then ignores the table"
    )
    show.set_defaults(run=run_show)


def run_from_sim(args: argparse.Namespace) -> int:
    from flora.flow.sim_support import reference_spec_from_sim

    try:
        spec = reference_spec_from_sim(args.task, args.image_size, seed=args.seed, variant=args.variant)
    except ValueError as exc:
        print(f"flora roi from-sim: {exc}", file=sys.stderr)
        return 2
    path = spec.save(args.out)
    boxes = ", ".join(f"{n} {spec.boxes[n].as_list()}" for n in spec.names)
    print(f"wrote {path}: {spec.task}, {spec.image_size[0]}x{spec.image_size[1]}, {boxes}")
    return 0


def _read_png(path: Path, depth: bool = False):
    import cv2
    import numpy as np

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if depth else cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: cannot read the image")
    if depth:
        if image.ndim != 2 or image.dtype != np.uint16:
            raise ValueError(f"{path}: depth must be a 16-bit single-channel PNG in millimetres")
        out = image.astype(np.float32) / 1000.0
        out[image == 0] = np.nan
        return out
    return np.ascontiguousarray(image[..., ::-1])


def _pairs(values: list[str], what: str) -> list[tuple[str, str]]:
    out = []
    for value in values:
        name, sep, rest = value.partition("=")
        if not sep or not name or not rest:
            raise ValueError(f"{what} must look like NAME=VALUE; got {value!r}")
        out.append((name.strip(), rest.strip()))
    return out


def run_make(args: argparse.Namespace) -> int:
    from flora.flow.roi import RoiSpec, RoiSpecError

    try:
        image = _read_png(args.image)
        depth = _read_png(args.depth, depth=True) if args.depth else None
        spec = RoiSpec.make(
            image,
            _pairs(args.box, "--box"),
            origin=args.origin,
            x_toward=args.x_toward,
            task=args.task,
            moves_with=dict(_pairs(args.moves_with, "--moves-with")),
            depth=depth,
            snap_x=args.snap_x,
            fixed=args.fixed,
            notes=f"made by `flora roi make` from {args.image.name}",
        )
    except (ValueError, RoiSpecError) as exc:
        print(f"flora roi make: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {spec.save(args.out)} with RoIs {', '.join(spec.names)}")
    return 0


def run_grab(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from flora.bags import BagError, BagReader
    from flora.flow.replay import COLOR_TOPIC, DEPTH_TOPIC
    from flora_msgs_py.sensors import image_from_msg

    try:
        reader = BagReader(args.bag)
        colors = [m for m in reader.messages([COLOR_TOPIC])]
    except BagError as exc:
        print(f"flora roi grab: {exc}", file=sys.stderr)
        return 2
    if not (0 <= args.index < len(colors)):
        print(f"flora roi grab: {args.bag} has {len(colors)} colour frames on {COLOR_TOPIC}", file=sys.stderr)
        return 2
    color = colors[args.index]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), image_from_msg(color.msg)[..., ::-1])
    print(f"wrote {args.out} (stamp {color.stamp_ns} ns)")
    if args.depth_out:
        depth = next((m for m in reader.messages([DEPTH_TOPIC]) if m.stamp_ns == color.stamp_ns), None)
        if depth is None:
            print(f"flora roi grab: no depth frame on {DEPTH_TOPIC} with stamp {color.stamp_ns}", file=sys.stderr)
            return 2
        d = image_from_msg(depth.msg)
        mm = np.where(np.isfinite(d), np.round(d * 1000.0), 0)
        cv2.imwrite(str(args.depth_out), np.clip(mm, 0, 65535).astype(np.uint16))
        print(f"wrote {args.depth_out}")
    return 0


def run_show(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from flora.flow.roi import RoiSpec, RoiSpecError

    try:
        spec = RoiSpec.load(args.spec)
    except RoiSpecError as exc:
        print(f"flora roi show: {exc}", file=sys.stderr)
        return 2
    image, boxes, scores = spec.reference_image, dict(spec.boxes), {}
    if args.image is not None:
        from flora.flow.camera import support_foreground
        from flora.flow.relocate import RelocationError, SiftRelocator

        try:
            image = _read_png(args.image)
            valid = support_foreground(_read_png(args.depth, depth=True)) if args.depth else None
            found = SiftRelocator().relocate(spec, image, valid)
        except RelocationError as exc:
            print(f"flora roi show: {exc}", file=sys.stderr)
            return 1
        except ValueError as exc:
            print(f"flora roi show: {exc}", file=sys.stderr)
            return 2
        boxes = {n: loc.box for n, loc in found.items()}
        scores = {n: f"{loc.method} {loc.confidence:.2f}" for n, loc in found.items()}
    scale = max(1, round(480 / min(image.shape[:2])))  # small sim frames are hard to read otherwise
    canvas = cv2.resize(
        np.ascontiguousarray(image[..., ::-1]), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST
    )
    for i, (name, box) in enumerate(boxes.items()):
        colour = tuple(int(c) for c in cv2.applyColorMap(np.array([[40 * i % 256]], np.uint8), cv2.COLORMAP_HSV)[0, 0])
        p0 = (int(box.x * scale), int(box.y * scale))
        p1 = (int((box.x + box.w) * scale), int((box.y + box.h) * scale))
        cv2.rectangle(canvas, p0, p1, colour, 2)
        cv2.putText(canvas, name, (p0[0] + 2, p0[1] + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1)
        print(f"{name:<12} {box.as_list()}  {scores.get(name, '')}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), canvas)
    print(f"wrote {args.out}")
    return 0
