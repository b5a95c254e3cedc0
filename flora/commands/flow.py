"""``flora flow``: the motion flow of recorded episodes (the same Flow-Generator the tracker node runs).

``flora flow extract --bag B --roi-spec R --out F`` replays the camera topics of bag B, relocates
the RoIs of spec R on each episode's first frame, tracks them, and writes ``/flora/flow``
(FlowState, canonical frame) and ``/flora/rois`` (RoiArray) to the bag F, with B's success
signal, episode events, sim ground truth and camera info copied as they are (and the colour and
depth images with ``--with-images``), so F alone is enough for ``flora learn``. Every field of
``flora.flow.generator.FlowConfig`` is an option here, with the same name and default.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path


def _config_fields():
    from flora.flow.generator import FlowConfig

    return [f for f in dataclasses.fields(FlowConfig) if f.init], FlowConfig()


def _flag(value: str) -> bool:
    if value.lower() in ("1", "true", "yes", "on"):
        return True
    if value.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {value!r}")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "flow",
        help="motion flow of recorded bags (RoI relocation + 3D tracking)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="flow_command", required=True, metavar="FLOW_COMMAND")
    extract = commands.add_parser("extract", help="replay a bag through the Flow-Generator, write the flow to a bag")
    extract.add_argument("--bag", type=Path, required=True, help="input MCAP bag (RealSense-style camera topics)")
    extract.add_argument("--roi-spec", type=Path, required=True, help="the task's RoI spec (*.roi.yaml)")
    extract.add_argument("--out", type=Path, required=True,
                         help="output MCAP bag (/flora/flow, /flora/rois, and the copied topics)")
    extract.add_argument("--with-images", action="store_true",
                         help="copy the colour and depth images too (a bigger bag that can be viewed or replayed)")
    extract.add_argument(
        "--relocator",
        choices=("sift", "dinov2"),
        default="sift",
        help="relocation back end (default sift; dinov2 needs --dino-weights)",
    )
    extract.add_argument(
        "--dino-weights",
        type=Path,
        default=None,
        help="local DINOv2 weights directory (config.json + model.safetensors); never downloaded",
    )
    config = extract.add_argument_group("flow generator (flora.flow.generator.FlowConfig)")
    fields, defaults = _config_fields()
    for f in fields:
        default = getattr(defaults, f.name)
        kind = _flag if isinstance(default, bool) else type(default)
        config.add_argument(
            f"--{f.name.replace('_', '-')}",
            dest=f"cfg_{f.name}",
            type=kind,
            metavar=f.name.upper(),
            default=default,
            help=f"FlowConfig.{f.name} (default {default})",
        )
    extract.set_defaults(run=run_extract)


def run_extract(args: argparse.Namespace) -> int:
    from flora.bags import BagError
    from flora.flow.generator import FlowConfig
    from flora.flow.replay import extract_flow
    from flora.flow.roi import RoiSpec, RoiSpecError

    fields, _ = _config_fields()
    try:
        config = FlowConfig(**{f.name: getattr(args, f"cfg_{f.name}") for f in fields})
        spec = RoiSpec.load(args.roi_spec)
        relocator = None
        if args.relocator == "dinov2":
            if args.dino_weights is None:
                print("flora flow extract: --relocator dinov2 needs --dino-weights DIR", file=sys.stderr)
                return 2
            from flora.flow.dino import DinoRelocator

            relocator = DinoRelocator(args.dino_weights)
        report = extract_flow(args.bag, spec, args.out, config, relocator=relocator, with_images=args.with_images)
    except (BagError, RoiSpecError, FileNotFoundError, ValueError) as exc:
        print(f"flora flow extract: {exc}", file=sys.stderr)
        return 2
    for e in report.episodes:
        if e.error:
            print(f"episode {e.episode}: NO FLOW — {e.error}", file=sys.stderr)
        else:
            rois = ", ".join(f"{n} {m} {c:.2f}" for n, (m, c) in e.relocation.items())
            stale = f", {e.stale_frames} out-of-order frames skipped" if e.stale_frames else ""
            print(f"episode {e.episode}: {e.frames} flow frames{stale}; relocation: {rois}")
    if report.unpaired_frames:
        print(f"{report.unpaired_frames} colour/depth frames without a partner were skipped")
    if not report.episodes:
        print(f"flora flow extract: no camera frames in {args.bag}", file=sys.stderr)
        return 1
    copied = ", ".join(f"{n} {t}" for t, n in report.copied.items())
    print(f"wrote {args.out}: {report.flows_written} FlowState messages; copied from the source: {copied or 'nothing'}")
    return 1 if report.failed else 0
