"""The program format (flora.potential.program): parameter specs, θ resolution, canonical source, dicts."""

from __future__ import annotations

import pytest

from flora.potential import ParameterSpec, PotentialProgram, ProgramError
from flora.potential.program import canonical_source

SRC = 'def potential(o_t, o_0, theta):\n    return theta["k"], 0\n'


def test_parameter_spec_converts_and_keeps_its_fields() -> None:
    p = ParameterSpec("k", 0, 1, 0.5, "gain, unitless")
    assert (p.low, p.high, p.default) == (0.0, 1.0, 0.5) and isinstance(p.low, float)
    assert ParameterSpec("pinned", 2.0, 2.0, 2.0).check(2) == 2.0
    assert ParameterSpec.from_dict(p.to_dict()) == p


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("k", 1.0, 0.0, 0.5), r"low 1 > high 0"),
        (("k", 0.0, 1.0, 2.0), r"default 2 is outside \[0, 1\]"),
        (("k", float("nan"), 1.0, 0.5), r"low must be finite"),
        (("k", 0.0, float("inf"), 0.5), r"high must be finite"),
        (("k", 0.0, 1.0, True), r"default must be a real number"),
        (("k", 0.0, "1", 0.5), r"high must be a real number"),
        (("_k", 0.0, 1.0, 0.5), r"must be a Python identifier"),
        (("class", 0.0, 1.0, 0.5), r"must be a Python identifier"),
        (("1k", 0.0, 1.0, 0.5), r"must be a Python identifier"),
        (("k-reach", 0.0, 1.0, 0.5), r"must be a Python identifier"),
    ],
)
def test_parameter_spec_rejects(args, match) -> None:
    with pytest.raises(ProgramError, match=match):
        ParameterSpec(*args)


def test_program_parameters_and_theta_resolution() -> None:
    prog = PotentialProgram("p", SRC, [ParameterSpec("k", 0.0, 1.0, 0.5), ParameterSpec("m", -1.0, 1.0, 0.0)])
    assert isinstance(prog.parameters, tuple) and prog.parameter_names == ("k", "m")
    assert prog.defaults() == {"k": 0.5, "m": 0.0}
    assert prog.resolve_theta({"m": 1}) == {"k": 0.5, "m": 1.0}
    assert prog.resolve_theta(None) == prog.defaults()
    assert prog.parameter("m").low == -1.0
    with pytest.raises(ProgramError, match=r"unknown parameter 'x' \(declared: k, m\)"):
        prog.resolve_theta({"x": 0.0})
    with pytest.raises(ProgramError, match=r"'k' = 3 is outside its bounds \[0, 1\]"):
        prog.resolve_theta({"k": 3})
    with pytest.raises(ProgramError, match=r"theta is missing 'm'"):
        prog.resolve_theta({"k": 0.1}, complete=True)
    with pytest.raises(ProgramError, match=r"unknown parameter 'z'"):
        prog.parameter("z")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(name="", source=SRC), r"program name"),
        (dict(name="a\nb", source=SRC), r"program name"),
        (dict(name="p", source=None), r"source must be a string"),
        (dict(name="p", source=SRC, parameters=(ParameterSpec("k", 0, 1, 0), ParameterSpec("k", 0, 2, 1))), "twice"),
        (dict(name="p", source=SRC, parameters=({"name": "k"},)), r"ParameterSpec objects"),
    ],
)
def test_program_rejects(kwargs, match) -> None:
    with pytest.raises(ProgramError, match=match):
        PotentialProgram(**kwargs)


def test_source_is_stored_in_canonical_form() -> None:
    messy = "\n\ndef potential(o_t, o_0, theta):  \r\n\tx = 1\t\r\n\treturn 0.0, 0\n\n\n"
    prog = PotentialProgram("p", messy)
    assert prog.source == "def potential(o_t, o_0, theta):\n        x = 1\n        return 0.0, 0\n"
    assert canonical_source(prog.source) == prog.source  # idempotent
    assert PotentialProgram("p", messy) == prog


def test_dict_round_trip_and_strict_keys() -> None:
    prog = PotentialProgram("p", SRC, (ParameterSpec("k", 0.0, 1.0, 0.5, "gain"),), "a description")
    assert PotentialProgram.from_dict(prog.to_dict()) == prog
    assert PotentialProgram.from_dict({"name": "p", "source": SRC}).parameters == ()
    with pytest.raises(ProgramError, match=r"program is missing 'source'"):
        PotentialProgram.from_dict({"name": "p"})
    with pytest.raises(ProgramError, match=r"unknown key\(s\) 'sauce'"):
        PotentialProgram.from_dict({"name": "p", "source": SRC, "sauce": 1})
    with pytest.raises(ProgramError, match=r"parameter is missing 'high'"):
        PotentialProgram.from_dict({"name": "p", "source": SRC, "parameters": [{"name": "k", "low": 0, "default": 0}]})
    with pytest.raises(ProgramError, match=r"parameters must be a list"):
        PotentialProgram.from_dict({"name": "p", "source": SRC, "parameters": "k"})
