"""The potential program format: source text plus the declared numerical parameters θ (paper IV-B).

A program separates the two halves the bi-level search optimises (paper V): the *symbolic structure*
is the ``source`` (proposed by an LLM or the built-in symbolic proposer), the *numerical parameters*
are the :class:`ParameterSpec` list (tuned by Bayesian optimisation inside their bounds). The source
defines::

    def potential(o_t, o_0, theta):
        ...
        return p, stage

where ``o_t`` and ``o_0`` are :class:`~flora.flow.MotionFlow` (current and first frame) and ``theta``
is a read-only mapping name → float holding every declared parameter.

This module is plain data with validation; running a program is :mod:`flora.potential.sandbox`'s job.
All validation failures raise :class:`ProgramError`, the one exception type a proposer has to catch.
"""

from __future__ import annotations

import keyword
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ParameterSpec", "PotentialProgram", "ProgramError", "canonical_source"]


class ProgramError(ValueError):
    """Anything wrong with a potential program: its text, its parameters, or what it did when run.

    ``reason`` is the bare problem; ``line`` (source line) and ``step`` (frame index within a
    trajectory) are added when known, and the message reads ``"line 3: <reason> at step 17"``.
    The structured fields let a proposer feed the reason back to an LLM without parsing text.
    """

    def __init__(self, reason: str, *, line: int | None = None, step: int | None = None) -> None:
        self.reason = reason
        self.line = line
        self.step = step
        prefix = f"line {line}: " if line is not None else ""
        suffix = f" at step {step}" if step is not None else ""
        super().__init__(f"{prefix}{reason}{suffix}")

    def with_context(self, *, line: int | None = None, step: int | None = None) -> ProgramError:
        """A copy with ``line``/``step`` filled in where this error does not have them yet."""
        return ProgramError(
            self.reason,
            line=self.line if self.line is not None else line,
            step=self.step if self.step is not None else step,
        )

    def __reduce__(self) -> tuple[Any, ...]:
        # Keyword-only arguments do not survive the default pickling (multiprocessing proposers need it).
        return (_rebuild_program_error, (self.reason, self.line, self.step))


def _rebuild_program_error(reason: str, line: int | None, step: int | None) -> ProgramError:
    return ProgramError(reason, line=line, step=step)


def _is_parameter_name(name: object) -> bool:
    # Names starting with "_" are rejected because the sandbox forbids them anywhere in program text.
    return isinstance(name, str) and name.isidentifier() and not keyword.iskeyword(name) and not name.startswith("_")


def _finite(what: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ProgramError(f"{what} must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ProgramError(f"{what} must be finite, got {out}")
    return out


def _format_bound(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class ParameterSpec:
    """One numerical parameter of a program: its name in ``theta``, its search box, and its default.

    The bounds are what the inner-loop BO searches and what an artifact's θ is checked against; the
    default is the proposer's physically plausible warm start (paper V-D).
    """

    name: str
    """Identifier used in the program as ``theta["name"]``; must not start with ``_``."""
    low: float
    """Lower bound (inclusive), in the parameter's own unit (metres, radians, or unitless)."""
    high: float
    """Upper bound (inclusive); ``low <= high``. ``low == high`` pins the parameter."""
    default: float
    """Warm-start value, ``low <= default <= high``."""
    description: str = ""
    """What the parameter means and its unit, for people and for the reflection prompt."""

    def __post_init__(self) -> None:
        if not _is_parameter_name(self.name):
            raise ProgramError(
                f"parameter name {self.name!r} must be a Python identifier that is not a keyword "
                "and does not start with '_'"
            )
        low = _finite(f"parameter {self.name!r} low", self.low)
        high = _finite(f"parameter {self.name!r} high", self.high)
        default = _finite(f"parameter {self.name!r} default", self.default)
        if low > high:
            raise ProgramError(f"parameter {self.name!r}: low {_format_bound(low)} > high {_format_bound(high)}")
        if not low <= default <= high:
            raise ProgramError(
                f"parameter {self.name!r}: default {_format_bound(default)} is outside "
                f"[{_format_bound(low)}, {_format_bound(high)}]"
            )
        if not isinstance(self.description, str):
            raise ProgramError(f"parameter {self.name!r}: description must be a string")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "default", default)
        object.__setattr__(self, "description", _canonical_text(self.description))

    def check(self, value: object) -> float:
        """``value`` as a float, or ProgramError when it is not finite or outside ``[low, high]``."""
        v = _finite(f"parameter {self.name!r}", value)
        if not self.low <= v <= self.high:
            raise ProgramError(
                f"parameter {self.name!r} = {v:g} is outside its bounds "
                f"[{_format_bound(self.low)}, {_format_bound(self.high)}]"
            )
        return v

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "low": self.low, "high": self.high, "default": self.default}
        if self.description:
            out["description"] = self.description
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ParameterSpec:
        _check_keys("parameter", data, required=("name", "low", "high", "default"), optional=("description",))
        return cls(
            name=data["name"],
            low=data["low"],
            high=data["high"],
            default=data["default"],
            description=data.get("description", ""),
        )


def _canonical_text(text: str) -> str:
    """Text with LF line ends and no trailing whitespace on any line (keeps YAML block style possible)."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    return "\n".join(line.rstrip() for line in lines).strip("\n")


def canonical_source(source: str) -> str:
    """The canonical form a program's source is stored in.

    LF line ends, no trailing whitespace, tabs in indentation expanded (to 8 columns, as Python's
    tokenizer counts them), no leading/trailing blank lines, one final newline. None of this changes
    what the program means (barring trailing spaces inside multi-line string literals); it is what lets
    an artifact hold the source as a readable YAML block literal, which PyYAML refuses for text with
    trailing spaces or tabs.
    """
    out = []
    for line in _canonical_text(source).split("\n"):
        stripped = line.lstrip(" \t")
        indent = line[: len(line) - len(stripped)]
        out.append(indent.expandtabs(8) + stripped)
    return "\n".join(out) + "\n"


def _check_keys(what: str, data: object, *, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    if not isinstance(data, Mapping):
        raise ProgramError(f"{what} must be a mapping, got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    if missing:
        raise ProgramError(f"{what} is missing {', '.join(repr(k) for k in missing)}")
    unknown = [k for k in data if k not in required and k not in optional]
    if unknown:
        allowed = ", ".join(required + optional)
        raise ProgramError(f"{what} has unknown key(s) {', '.join(repr(k) for k in unknown)} (allowed: {allowed})")


@dataclass(frozen=True)
class PotentialProgram:
    """A symbolic potential φ: the source of ``potential(o_t, o_0, theta)`` and its declared θ.

    Constructing one checks only the data (names, bounds, uniqueness); whether the source is an
    acceptable program is checked by :func:`flora.potential.validate_source` / ``compile_program``,
    so this module stays free of the sandbox. ``source`` is stored in :func:`canonical_source` form.
    """

    name: str
    """Short label (e.g. ``"reach_grasp_lift_v3"``) used in logs, artifacts and reflection prompts."""
    source: str
    """Program text defining ``potential``; untrusted, run only through the sandbox."""
    parameters: tuple[ParameterSpec, ...] = ()
    """Declared numerical parameters, in the order BO sees them."""
    description: str = ""
    """Free text: the strategy the program encodes, for people and the reflection prompt."""
    _by_name: dict[str, ParameterSpec] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or "\n" in self.name:
            raise ProgramError(f"program name must be a non-empty single-line string, got {self.name!r}")
        if not isinstance(self.source, str):
            raise ProgramError(f"program source must be a string, got {type(self.source).__name__}")
        if not isinstance(self.description, str):
            raise ProgramError("program description must be a string")
        params = tuple(self.parameters)
        for p in params:
            if not isinstance(p, ParameterSpec):
                raise ProgramError(f"parameters must be ParameterSpec objects, got {type(p).__name__}")
        by_name: dict[str, ParameterSpec] = {}
        for p in params:
            if p.name in by_name:
                raise ProgramError(f"parameter {p.name!r} is declared twice")
            by_name[p.name] = p
        object.__setattr__(self, "name", self.name.strip())
        object.__setattr__(self, "source", canonical_source(self.source))
        object.__setattr__(self, "description", _canonical_text(self.description))
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "_by_name", by_name)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def parameter(self, name: str) -> ParameterSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise ProgramError(self._unknown(name)) from None

    def defaults(self) -> dict[str, float]:
        """θ with every parameter at its default (the proposer's warm start)."""
        return {p.name: p.default for p in self.parameters}

    def _unknown(self, name: object) -> str:
        declared = ", ".join(self.parameter_names) or "none"
        return f"unknown parameter {name!r} (declared: {declared})"

    def resolve_theta(self, theta: Mapping[str, object] | None, *, complete: bool = False) -> dict[str, float]:
        """θ checked against the declarations: every value finite and within bounds, no unknown names.

        Declared parameters that ``theta`` omits take their defaults, unless ``complete`` is set (an
        artifact must state every value), in which case an omission is an error. Returns a new dict in
        declaration order.
        """
        given = {} if theta is None else theta
        if not isinstance(given, Mapping):
            raise ProgramError(f"theta must be a mapping name -> float, got {type(given).__name__}")
        for key in given:
            if key not in self._by_name:
                raise ProgramError(self._unknown(key))
        if complete:
            missing = [n for n in self.parameter_names if n not in given]
            if missing:
                raise ProgramError(f"theta is missing {', '.join(repr(n) for n in missing)}")
        return {p.name: p.check(given[p.name]) if p.name in given else p.default for p in self.parameters}

    def to_dict(self) -> dict[str, Any]:
        """Plain data (str/float/list/dict) for YAML; the inverse of :meth:`from_dict`."""
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["parameters"] = [p.to_dict() for p in self.parameters]
        out["source"] = self.source
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PotentialProgram:
        _check_keys("program", data, required=("name", "source"), optional=("parameters", "description"))
        raw_params = data.get("parameters") or []
        if not isinstance(raw_params, list | tuple):
            raise ProgramError("program parameters must be a list of mappings")
        return cls(
            name=data["name"],
            source=data["source"],
            parameters=tuple(ParameterSpec.from_dict(p) for p in raw_params),
            description=data.get("description", "") or "",
        )
