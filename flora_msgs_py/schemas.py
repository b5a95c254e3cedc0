"""ROS 2 message definitions as MCAP schema text, without rclpy.

An MCAP channel with ``ros2msg`` encoding carries its message definition as schema data, in the
format rosbag2 writes: the type's own ``.msg`` text, then each type it depends on, each after a
line of 80 ``=`` and a ``MSG: pkg/Type`` line. This module finds ``.msg`` files in the installed
ROS share directories (the ROS wheels or a system ROS; ``flora_msgs`` also from this repository's
source tree) and assembles that text, so bags can be written by plain Python.
"""

from __future__ import annotations

import os
import re
import sys
from functools import cache
from pathlib import Path

REPO_MSGS = Path(__file__).resolve().parent.parent / "ros_ws" / "src"
DELIMITER = "=" * 80
PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)
_ARRAY_SUFFIX = re.compile(r"\[[^\]]*\]$")
_BOUNDED_STRING = re.compile(r"^(w?string)<=\d+$")


class SchemaNotFoundError(LookupError):
    """A message type whose ``.msg`` definition is in none of the searched directories."""


def search_roots() -> list[Path]:
    """Share directories to look in: AMENT_PREFIX_PATH prefixes, this interpreter's prefix, the repo."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    roots = [Path(p) / "share" for p in prefixes]
    roots.append(REPO_MSGS)
    return roots


def normalize_type(type_name: str) -> tuple[str, str]:
    """``"pkg/msg/Type"`` or ``"pkg/Type"`` → ``("pkg", "Type")``."""
    parts = type_name.strip().split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"not a ROS message type name: {type_name!r} (expected 'pkg/msg/Type' or 'pkg/Type')")


@cache
def message_definition(type_name: str) -> str:
    """The ``.msg`` text of one type."""
    package, name = normalize_type(type_name)
    for root in search_roots():
        path = root / package / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    searched = ", ".join(str(r) for r in search_roots())
    raise SchemaNotFoundError(f"no definition of {package}/msg/{name} found under: {searched}")


def field_types(definition: str, package: str) -> list[str]:
    """Complex (non-primitive) field types a definition refers to, as ``pkg/Type``, in order."""
    found: list[str] = []
    for raw in definition.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2:
            continue
        field_type, field_name = tokens[0], tokens[1]
        if "=" in field_name or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # a constant such as "uint8 START=0"
        base = _ARRAY_SUFFIX.sub("", field_type)
        if base in PRIMITIVE_TYPES or _BOUNDED_STRING.match(base):
            continue
        if "/" not in base:
            base = "std_msgs/Header" if base == "Header" else f"{package}/{base}"
        found.append("/".join(normalize_type(base)))
    return found


@cache
def schema_text(type_name: str) -> str:
    """The full MCAP ``ros2msg`` schema text of a type: its definition plus every dependency once."""
    package, name = normalize_type(type_name)
    root_definition = message_definition(f"{package}/{name}")
    parts = [root_definition.rstrip("\n")]
    seen = {f"{package}/{name}"}
    pending = field_types(root_definition, package)
    while pending:
        dependency = pending.pop(0)
        if dependency in seen:
            continue
        seen.add(dependency)
        text = message_definition(dependency)
        parts.append(f"{DELIMITER}\nMSG: {dependency}\n{text.rstrip(chr(10))}")
        pending.extend(field_types(text, normalize_type(dependency)[0]))
    return "\n".join(parts) + "\n"


def schema_name(type_name: str) -> str:
    """The schema name rosbag2 uses: ``pkg/msg/Type``."""
    package, name = normalize_type(type_name)
    return f"{package}/msg/{name}"
