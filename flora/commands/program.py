"""``flora program``: check a potential program or reward artifact, and list what programs may use."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("program", help="check potential programs and reward artifacts",
                                   description=__doc__)
    commands = parser.add_subparsers(dest="program_command", required=True, metavar="PROGRAM_COMMAND")
    check = commands.add_parser(
        "check", help="validate a reward artifact or a program file (YAML: name, source, parameters)",
        description="Validate a reward artifact (the YAML `flora learn` writes) or a bare program file: the "
        "program text passes the restricted evaluator's static checks, θ lies within its declared bounds, and "
        "the shaping settings are valid. Exit code 0 when valid, 1 otherwise, with the problem named.",
    )
    check.add_argument("file", type=Path)
    check.set_defaults(run=run_check)
    primitives = commands.add_parser("primitives", help="print the language rules and flow primitives for programs")
    primitives.set_defaults(run=run_primitives)


def run_check(args: argparse.Namespace) -> int:
    import yaml

    from flora.artifact import ArtifactError, RewardArtifact
    from flora.potential import PotentialProgram, ProgramError, compile_program

    try:
        data = yaml.safe_load(args.file.read_text())
    except (OSError, yaml.YAMLError) as exc:
        print(f"{args.file}: cannot read: {exc}")
        return 1
    try:
        if isinstance(data, dict) and "format_version" in data:
            artifact = RewardArtifact.load(args.file)
            compiled, program = artifact.compile(), artifact.program
            print(f"{args.file}: reward artifact OK — program {program.name!r}, γ={artifact.gamma}, "
                  f"K={artifact.num_milestones}, φ_max={artifact.phi_max}")
            theta = artifact.theta
        else:
            program = PotentialProgram.from_dict(data)
            compiled = compile_program(program)
            print(f"{args.file}: program {program.name!r} OK")
            theta = program.defaults()
    except (ArtifactError, ProgramError, ValueError, TypeError) as exc:
        print(f"{args.file}: invalid: {exc}")
        return 1
    for spec in program.parameters:
        print(f"  θ {spec.name} = {theta.get(spec.name, spec.default):g}  in [{spec.low:g}, {spec.high:g}]")
    unused = set(program.parameter_names) - set(compiled.referenced_parameters)
    if unused:
        print(f"  note: declared but never read by the program: {', '.join(sorted(unused))}")
    return 0


def run_primitives(args: argparse.Namespace) -> int:
    from flora.potential import describe_language, describe_primitives

    print(describe_language())
    print()
    print(describe_primitives())
    return 0
