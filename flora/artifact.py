"""The reward artifact: everything needed to reproduce a learned FLORA reward, in one YAML file.

What offline learning produces and what the potential and reward nodes load (DESIGN.md, "The reward
artifact"): the potential program (source + declared parameters with bounds), the tuned θ, the
PBRS-MS settings (γ, K, φ_max, bonuses), the RoI spec the program expects, the surrogate scores on
train/val, and provenance (bags, proposer, seed, versions, creation time).

The file is meant to be read and edited by a person: the program source is a YAML block literal
(``source: |``), θ sits next to the bounds it must respect, and :meth:`RewardArtifact.load` checks
everything again (format version, keys, θ within bounds, the program against the sandbox's static
rules, the program's RoI names against the RoI spec, the shaping values against
:class:`~flora.shaping.PBRSMSConfig`), raising :class:`ArtifactError` naming the file and the problem.
"""

from __future__ import annotations

import datetime as _dt
import numbers
import os
import platform
import tempfile
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import yaml

import flora
from flora.potential import (
    DEFAULT_TIME_LIMIT_S,
    CompiledPotential,
    PotentialProgram,
    ProgramError,
    compile_program,
    literal_roi_names,
    validate_program,
)

if TYPE_CHECKING:  # flora.shaping is imported where it is used; see shaping_config
    from flora.shaping import PBRSMS, PBRSMSConfig

__all__ = ["FORMAT_VERSION", "ArtifactError", "RewardArtifact", "make_provenance"]

FORMAT_VERSION = 1
"""Version of the YAML layout written by :meth:`RewardArtifact.save`; bump on incompatible changes."""

_HEADER = """\
# FLORA reward artifact (flora.artifact.RewardArtifact), format_version {version}.
# Hand-editable: theta values must stay within the program's parameter bounds; the program source is
# plain Python run by the restricted evaluator (flora.potential); RewardArtifact.load re-checks it all.
"""
_TOP_KEYS = ("format_version", "program", "theta", "shaping", "roi_spec", "scores", "provenance")
_REQUIRED_TOP_KEYS = ("format_version", "program", "theta", "shaping", "roi_spec")
_SHAPING_KEYS = ("gamma", "num_milestones", "phi_max", "bonuses")


class ArtifactError(ValueError):
    """A reward artifact that cannot be used; the message names the file (when loading) and the problem."""


def _plain(value: Any, where: str) -> Any:
    """``value`` as plain YAML-safe data (dict/list/str/int/float/bool/None); numpy scalars unwrapped."""
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, str | bool | int | float):
        return value
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ArtifactError(f"{where}: keys must be strings, got {k!r}")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise ArtifactError(f"{where}: {type(value).__name__} cannot be stored in an artifact (plain data only)")


def make_provenance(
    bags: Sequence[str] = (), proposer: str = "", seed: int | None = None, **extra: Any
) -> dict[str, Any]:
    """Provenance for a new artifact: the inputs given plus library versions and a UTC timestamp."""
    return {
        "bags": [str(b) for b in bags],
        "proposer": proposer,
        "seed": seed,
        "versions": {"flora": flora.__version__, "numpy": np.__version__, "python": platform.python_version()},
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        **extra,
    }


@dataclass(frozen=True)
class RewardArtifact:
    """A learned reward: potential program + θ + PBRS-MS settings + what it expects + where it came from.

    Validated on construction (ArtifactError naming the field); use ``dataclasses.replace`` to derive
    a changed copy, which is validated again.
    """

    program: PotentialProgram
    """The symbolic structure φ with its declared parameters (bounds, defaults)."""
    theta: Mapping[str, float]
    """Tuned value of every declared parameter, each within its bounds. Stored in declaration order."""
    gamma: float
    """Discount γ of PBRS-MS; must equal the learner's discount (optimal-policy invariance)."""
    num_milestones: int
    """Number of milestones K."""
    phi_max: float
    """Potential ceiling φ_max that the K milestones partition."""
    bonuses: float | Sequence[float]
    """Milestone bonuses R̂_1..R̂_K (one number for all, or K numbers); stored as a tuple of K floats."""
    roi_spec: Mapping[str, Any]
    """The RoIs the program expects; for now a plain mapping with at least ``names`` (list of str)."""
    scores: Mapping[str, Any] = field(default_factory=dict)
    """Surrogate scores, e.g. ``{"train": {"J": ..., "C_stage": ...}, "val": {...}}`` (plain data)."""
    provenance: Mapping[str, Any] = field(default_factory=dict)
    """Bags, proposer, seed, versions, creation time (see :func:`make_provenance`); plain data."""

    format_version: ClassVar[int] = FORMAT_VERSION

    def __post_init__(self) -> None:
        if not isinstance(self.program, PotentialProgram):
            raise ArtifactError(f"program must be a PotentialProgram, got {type(self.program).__name__}")
        try:
            validate_program(self.program)
        except ProgramError as exc:
            raise ArtifactError(f"program {self.program.name!r}: {exc}") from exc
        try:
            theta = self.program.resolve_theta(self.theta, complete=True)
        except ProgramError as exc:
            raise ArtifactError(f"theta: {exc.reason}") from exc
        config = self._shaping(self.gamma, self.num_milestones, self.phi_max, self.bonuses)
        roi_spec = _plain(self.roi_spec, "roi_spec")
        if not isinstance(roi_spec, dict):
            raise ArtifactError("roi_spec must be a mapping")
        names = roi_spec.get("names")
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise ArtifactError("roi_spec.names must be a non-empty list of RoI names")
        if len(set(names)) != len(names):
            raise ArtifactError(f"roi_spec.names has duplicates: {names}")
        missing = sorted(literal_roi_names(self.program.source) - set(names))
        if missing:
            raise ArtifactError(f"the program uses RoI(s) {missing} that roi_spec.names {names} does not list")
        for name, value in (("scores", self.scores), ("provenance", self.provenance)):
            plain = _plain(value, name)
            if not isinstance(plain, dict):
                raise ArtifactError(f"{name} must be a mapping")
            object.__setattr__(self, name, plain)
        object.__setattr__(self, "theta", types.MappingProxyType(theta))  # read-only: bounds checked once
        object.__setattr__(self, "gamma", config.gamma)
        object.__setattr__(self, "num_milestones", config.num_milestones)
        object.__setattr__(self, "phi_max", config.phi_max)
        object.__setattr__(self, "bonuses", tuple(config.bonuses))
        object.__setattr__(self, "roi_spec", roi_spec)

    @staticmethod
    def _shaping(gamma: Any, num_milestones: Any, phi_max: Any, bonuses: Any) -> PBRSMSConfig:
        # PBRSMSConfig is the one definition of valid PBRS-MS settings; imported here so this module
        # imports even before (or without) the shaping code.
        from flora.shaping import PBRSMSConfig

        if isinstance(bonuses, list):
            bonuses = tuple(bonuses)
        try:
            return PBRSMSConfig(gamma=gamma, num_milestones=num_milestones, phi_max=phi_max, bonuses=bonuses)
        except (TypeError, ValueError) as exc:
            raise ArtifactError(f"shaping: {exc}") from exc

    # -- using it ------------------------------------------------------------------------------------
    def compile(self, time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> CompiledPotential:
        """The program ready to run in the sandbox; call it with ``self.theta``."""
        return compile_program(self.program, time_limit_s)

    def shaping_config(self) -> PBRSMSConfig:
        """The PBRS-MS settings as the shaping module's config."""
        return self._shaping(self.gamma, self.num_milestones, self.phi_max, self.bonuses)

    def make_shaper(self) -> PBRSMS:
        """A fresh PBRS-MS shaper (milestone state at its start) for this reward."""
        from flora.shaping import PBRSMS

        return PBRSMS.from_config(self.shaping_config())

    # -- plain data ----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain data in the YAML layout (the inverse of :meth:`from_dict`)."""
        return {
            "format_version": FORMAT_VERSION,
            "program": self.program.to_dict(),
            "theta": dict(self.theta),
            "shaping": {
                "gamma": self.gamma,
                "num_milestones": self.num_milestones,
                "phi_max": self.phi_max,
                "bonuses": list(self.bonuses),
            },
            "roi_spec": self.roi_spec,
            "scores": self.scores,
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, data: Any) -> RewardArtifact:
        """Build and validate from plain data; ArtifactError naming the problem."""
        if not isinstance(data, Mapping):
            raise ArtifactError(f"an artifact must be a mapping, got {type(data).__name__}")
        if "format_version" not in data:
            raise ArtifactError("missing key 'format_version'")
        version = data["format_version"]
        if isinstance(version, bool) or version != FORMAT_VERSION:
            raise ArtifactError(f"unsupported format_version {version!r} (this version reads {FORMAT_VERSION})")
        _check_keys("artifact", data, _REQUIRED_TOP_KEYS, _TOP_KEYS)
        shaping = data["shaping"]
        _check_keys("shaping", shaping, _SHAPING_KEYS, _SHAPING_KEYS)
        try:
            program = PotentialProgram.from_dict(data["program"])
        except ProgramError as exc:
            raise ArtifactError(f"program: {exc}") from exc
        theta = data["theta"]
        if theta is None or not isinstance(theta, Mapping):
            raise ArtifactError("theta must be a mapping name -> value")
        return cls(
            program=program,
            theta=theta,
            gamma=shaping["gamma"],
            num_milestones=shaping["num_milestones"],
            phi_max=shaping["phi_max"],
            bonuses=shaping["bonuses"],
            roi_spec=data["roi_spec"],
            scores=data.get("scores") or {},
            provenance=data.get("provenance") or {},
        )

    # -- files ---------------------------------------------------------------------------------------
    def to_yaml(self) -> str:
        body = yaml.dump(self.to_dict(), Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=110)
        return _HEADER.format(version=FORMAT_VERSION) + body

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the artifact as one YAML file (atomically: readers never see half a file)."""
        path = Path(path)
        text = self.to_yaml()
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RewardArtifact:
        """Read and validate an artifact file; ArtifactError naming the file and the problem."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ArtifactError(f"{path}: cannot read: {exc}") from exc
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ArtifactError(f"{path}: not valid YAML: {exc}") from exc
        try:
            return cls.from_dict(data)
        except ArtifactError as exc:
            raise ArtifactError(f"{path}: {exc}") from exc


def _check_keys(what: str, data: Any, required: tuple[str, ...], allowed: tuple[str, ...]) -> None:
    if not isinstance(data, Mapping):
        raise ArtifactError(f"{what} must be a mapping, got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    if missing:
        raise ArtifactError(f"{what}: missing key(s) {', '.join(repr(k) for k in missing)}")
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise ArtifactError(
            f"{what}: unknown key(s) {', '.join(repr(k) for k in unknown)} (allowed: {', '.join(allowed)})"
        )


class _Dumper(yaml.SafeDumper):
    """Block literals for multi-line text (the program), flow style for short lists of numbers."""


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    # PyYAML silently falls back to a quoted scalar when a block literal cannot hold the text (e.g.
    # trailing spaces); PotentialProgram stores its source in a canonical form that avoids that.
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


def _represent_list(dumper: yaml.SafeDumper, value: list[Any]) -> yaml.SequenceNode:
    scalars = all(isinstance(v, numbers.Number | str) and not (isinstance(v, str) and "\n" in v) for v in value)
    flow = scalars and len(value) <= 16
    return dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=flow)


_Dumper.add_representer(str, _represent_str)
_Dumper.add_representer(list, _represent_list)
