"""The `flora` CLI: every subcommand has --help, and the entry point installed by the package runs."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flora.cli import COMMAND_MODULES, build_parser


def subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_every_command_module_registers_a_subcommand() -> None:
    assert len(subcommands()) == len(COMMAND_MODULES)


@pytest.mark.parametrize("name", subcommands())
def test_help_of_each_subcommand(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([name, "--help"])
    assert exit_info.value.code == 0
    assert f"usage: flora {name}" in capsys.readouterr().out


def test_installed_console_script_runs() -> None:
    flora = shutil.which("flora", path=str(Path(sys.executable).parent))
    assert flora, "the package installs a `flora` console script (make setup)"
    result = subprocess.run([flora, "info"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "flora" in result.stdout and "rclpy" in result.stdout


def test_program_check_accepts_valid_and_names_the_problem(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import yaml

    from flora.cli import main
    from flora.potential import ParameterSpec, PotentialProgram

    program = PotentialProgram(
        "reach",
        "def potential(o_t, o_0, theta):\n"
        '    return progress(distance(o_t, "gripper", "object"), theta["d0"], 0.0), 0\n',
        (ParameterSpec("d0", 0.05, 0.5, 0.2),),
    )
    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(yaml.safe_dump(program.to_dict()))
    bad.write_text(yaml.safe_dump({**program.to_dict(), "source": "import os\n" + program.source}))
    assert main(["program", "check", str(good)]) == 0
    assert "program 'reach' OK" in capsys.readouterr().out
    assert main(["program", "check", str(bad)]) == 1
    assert "import is not allowed" in capsys.readouterr().out
    assert main(["program", "primitives"]) == 0
    assert "distance(" in capsys.readouterr().out
