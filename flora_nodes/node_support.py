"""What every FLORA node shares: parameters from a core dataclass, and a clean ``main``.

STYLE: one dataclass per component documents its fields once; a node declares exactly those
fields as ROS parameters (same names, same defaults), so ``--ros-args -p name:=value`` and the
launcher's YAML set them without a second copy of the list.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import typing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

T = TypeVar("T")

EPISODE_EVENTS_KEPT = 2  # an episode's START and the END before or after it


def episode_event_qos() -> QoSProfile:
    """EpisodeEvent QoS of every publisher and of the nodes that must hear each START (roi, tracker, success).

    Reliable and transient-local, the last two events kept: a subscriber that matches a publisher
    after an event was sent (discovery completes on the publisher's side first; seen under load)
    still gets it, and one that joins mid-episode gets that episode's START. A publisher of your own
    must be transient-local too (``ros2 topic pub --qos-durability transient_local …``): DDS does not
    connect a volatile publisher to a transient-local subscription. Volatile subscribers (recorder,
    ``ros2 topic echo``) connect to these publishers as before.
    """
    return QoSProfile(depth=EPISODE_EVENTS_KEPT, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _ros_default(value: Any) -> Any:
    """ROS parameters have no tuples or None: tuples become lists, None an empty string."""
    if isinstance(value, tuple):
        numbers = [v for v in value if isinstance(v, int | float) and not isinstance(v, bool)]
        if numbers and len(numbers) == len(value) and not all(isinstance(v, int) for v in value):
            return [float(v) for v in value]  # one ROS array type: mixed ints and floats become doubles
        return list(value)
    return "" if value is None else value


def declare_dataclass_parameters(node: Node, cls: type[T], prefix: str = "", **overrides: Any) -> T:
    """Declare one parameter per field of ``cls`` and build an instance from their values.

    ``cls`` is a config dataclass whose fields all have defaults. Nested dataclass fields are
    flattened with dots (``limits.max_step``). ``overrides`` replace defaults, not values set from
    outside. Invalid values raise the dataclass's own ValueError.
    """
    defaults = cls()
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not f.init or f.name.startswith("_"):
            continue
        name = f"{prefix}{f.name}"
        default = overrides.get(f.name, getattr(defaults, f.name))
        if dataclasses.is_dataclass(hints.get(f.name)):
            values[f.name] = declare_dataclass_parameters(node, hints[f.name], prefix=f"{name}.")
            continue
        if isinstance(default, tuple) and not default:
            # rclpy types an empty list as a byte array, which a list of strings cannot then set.
            value = node.declare_parameter(name, Parameter.Type.STRING_ARRAY).value or ()
        else:
            value = node.declare_parameter(name, _ros_default(default)).value
        if isinstance(default, tuple):
            value = tuple(value)
        elif default is None and value == "":
            value = None
        values[f.name] = value
    return cls(**values)


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Init rclpy, spin the node until Ctrl-C or SIGTERM, shut down cleanly; exit code 0 on a normal stop."""
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    rclpy.init(args=list(sys.argv if args is None else args))
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
