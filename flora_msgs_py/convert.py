"""flora_msgs ⇄ numpy and core objects.

Every ``*_fields`` function returns a plain dict shaped like the message (nested dicts for nested
messages, lists for arrays). The same dict is written to MCAP by ``mcap_ros2`` without rclpy, and
turned into an rclpy message by :func:`to_ros`. The ``*_from_msg`` readers are duck-typed: they
accept rclpy messages and the objects ``mcap_ros2`` decodes alike, so online nodes and offline
bag replay share one conversion.
"""

from __future__ import annotations

import array
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from flora.flow.motion_flow import MotionFlow

if TYPE_CHECKING:
    from flora.flow.relocate import RoiLocation

NS_PER_S = 1_000_000_000
EPISODE_START = 0
EPISODE_END = 1


def stamp_fields(stamp_ns: int) -> dict[str, int]:
    if stamp_ns < 0:
        raise ValueError(f"negative stamp {stamp_ns} ns")
    return {"sec": int(stamp_ns // NS_PER_S), "nanosec": int(stamp_ns % NS_PER_S)}


def header_fields(stamp_ns: int, frame_id: str = "") -> dict[str, Any]:
    return {"stamp": stamp_fields(stamp_ns), "frame_id": frame_id}


def stamp_ns_of(msg: Any) -> int:
    """Header stamp of a message in nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _floats(values: Any, dtype: type = np.float32) -> list[float]:
    return np.asarray(values, dtype=dtype).reshape(-1).tolist()


def flow_state_fields(flow: MotionFlow, stamp_ns: int, episode: int, step: int, frame_id: str = "") -> dict:
    return {
        "header": header_fields(stamp_ns, frame_id),
        "episode": int(episode),
        "step": int(step),
        "canonical_frame_id": flow.canonical_frame_id,
        "names": list(flow.names),
        "counts": [int(c) for c in flow.counts],
        "points": _floats(flow.points),
        "visible": [int(v) for v in flow.visible],
        "centres": [] if flow.centres is None else _floats(flow.centres),
    }


def motion_flow_from_msg(msg: Any) -> MotionFlow:
    """FlowState → MotionFlow; raises ValueError when the arrays do not agree with each other."""
    points = np.asarray(msg.points, dtype=np.float64)
    if points.size % 3:
        raise ValueError(f"FlowState.points has {points.size} values, not a multiple of 3")
    visible = np.frombuffer(bytes(msg.visible), dtype=np.uint8) if msg.visible is not None else []
    # Bags recorded before FlowState had centres decode without the field.
    raw = getattr(msg, "centres", None)
    centres = np.asarray([] if raw is None else raw, dtype=np.float64)
    if centres.size and centres.size != 3 * len(msg.names):
        raise ValueError(f"FlowState.centres has {centres.size} values for {len(msg.names)} RoIs")
    return MotionFlow(
        names=tuple(msg.names),
        counts=np.asarray(msg.counts, dtype=np.int64),
        points=points.reshape(-1, 3),
        visible=np.asarray(visible, dtype=bool),
        canonical_frame_id=str(msg.canonical_frame_id),
        centres=centres.reshape(-1, 3) if centres.size else None,
    )


def roi_array_fields(
    names: Sequence[str],
    boxes: np.ndarray,
    scores: Sequence[float],
    stamp_ns: int,
    episode: int,
    step: int,
    methods: Sequence[str] | None = None,
    masks: Sequence[np.ndarray | None] | None = None,
) -> dict:
    """RoiArray fields; ``masks`` are (H, W) bool arrays (None where the relocator gives none)."""
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    if not (len(names) == len(boxes) == len(scores)):
        raise ValueError(f"RoiArray: {len(names)} names, {len(boxes)} boxes, {len(scores)} scores")
    methods = list(methods) if methods is not None else [""] * len(names)
    masks = list(masks) if masks is not None else [None] * len(names)
    if len(methods) != len(names) or len(masks) != len(names):
        raise ValueError(f"RoiArray: {len(names)} names but {len(methods)} methods and {len(masks)} masks")
    return {
        "header": header_fields(stamp_ns),
        "episode": int(episode),
        "step": int(step),
        "names": list(names),
        "boxes": _floats(boxes),
        "scores": _floats(scores),
        "methods": methods,
        "masks": [_mask_fields(m, stamp_ns) for m in masks],
    }


def _mask_fields(mask: np.ndarray | None, stamp_ns: int) -> dict:
    if mask is None:
        return {"header": header_fields(stamp_ns), "height": 0, "width": 0, "encoding": "mono8", "is_bigendian": 0,
                "step": 0, "data": b""}
    m = np.asarray(mask, dtype=bool)
    h, w = m.shape
    return {"header": header_fields(stamp_ns), "height": h, "width": w, "encoding": "mono8", "is_bigendian": 0,
            "step": w, "data": (m.astype(np.uint8) * 255).tobytes()}


def rois_from_msg(msg: Any) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """RoiArray → (names, boxes (N, 4) as x, y, w, h, scores (N,))."""
    boxes = np.asarray(msg.boxes, dtype=np.float64)
    if boxes.size != 4 * len(msg.names):
        raise ValueError(f"RoiArray: {boxes.size} box values for {len(msg.names)} RoIs")
    return tuple(msg.names), boxes.reshape(-1, 4), np.asarray(msg.scores, dtype=np.float64)


def roi_masks_from_msg(msg: Any) -> list[np.ndarray | None]:
    """The RoiArray's masks as (H, W) bool arrays, None where none was sent."""
    out: list[np.ndarray | None] = []
    for image in msg.masks:
        if int(image.height) == 0 or int(image.width) == 0:
            out.append(None)
            continue
        data = np.frombuffer(bytes(image.data), dtype=np.uint8)
        out.append(data.reshape(int(image.height), int(image.width)) > 0)
    return out


def roi_locations_from_msg(msg: Any) -> dict[str, RoiLocation]:
    """RoiArray → the RoI locations a FlowGenerator starts from (no transform: it is not sent)."""
    from flora.flow.relocate import RoiLocation
    from flora.flow.roi import Box

    names, boxes, scores = rois_from_msg(msg)
    masks = roi_masks_from_msg(msg) or [None] * len(names)
    methods = list(msg.methods) if len(msg.methods) == len(names) else [""] * len(names)
    if len(masks) != len(names):
        raise ValueError(f"RoiArray: {len(masks)} masks for {len(names)} RoIs")
    return {n: RoiLocation(n, Box(*(float(v) for v in boxes[i])), float(scores[i]), methods[i], None, mask=masks[i])
            for i, n in enumerate(names)}


def potential_state_fields(
    potential: float, stage: int, stamp_ns: int, episode: int, step: int, valid: bool = True, error: str = ""
) -> dict:
    return {
        "header": header_fields(stamp_ns),
        "episode": int(episode),
        "step": int(step),
        "potential": float(potential),
        "stage": int(stage),
        "valid": bool(valid),
        "error": error,
    }


def reward_state_fields(
    *,
    reward: float,
    env_reward: float,
    local_pbrs: float,
    global_ms: float,
    milestone: int,
    potential: float,
    stage: int,
    success: bool,
    done: bool,
    stamp_ns: int,
    episode: int,
    step: int,
) -> dict:
    return {
        "header": header_fields(stamp_ns),
        "episode": int(episode),
        "step": int(step),
        "reward": float(reward),
        "env_reward": float(env_reward),
        "local_pbrs": float(local_pbrs),
        "global_ms": float(global_ms),
        "milestone": int(milestone),
        "potential": float(potential),
        "stage": int(stage),
        "success": bool(success),
        "done": bool(done),
    }


def episode_event_fields(
    event: int, episode: int, stamp_ns: int, task: str = "", variant: str = "", seed: int = 0, success: bool = False
) -> dict:
    if event not in (EPISODE_START, EPISODE_END):
        raise ValueError(f"EpisodeEvent.event must be START ({EPISODE_START}) or END ({EPISODE_END}), got {event}")
    return {
        "header": header_fields(stamp_ns),
        "episode": int(episode),
        "event": int(event),
        "success": bool(success),
        "task": task,
        "variant": variant,
        "seed": int(seed),
    }


def action_fields(delta: Sequence[float], gripper: float, stamp_ns: int, episode: int, step: int) -> dict:
    return {
        "header": header_fields(stamp_ns),
        "episode": int(episode),
        "step": int(step),
        "delta": _floats(delta),
        "gripper": float(gripper),
    }


def action_from_msg(msg: Any) -> tuple[np.ndarray, float]:
    """Action → (delta, gripper). Shape and finiteness are checked by whoever executes it."""
    return np.asarray(msg.delta, dtype=np.float64), float(msg.gripper)


def success_signal_fields(success: bool, source: str, stamp_ns: int, episode: int, step: int) -> dict:
    return {
        "header": header_fields(stamp_ns),
        "episode": int(episode),
        "step": int(step),
        "success": bool(success),
        "source": source,
    }


def sim_ground_truth_fields(
    keypoints: Mapping[str, Sequence[float]],
    progress: float,
    stage: int,
    stage_name: str,
    success: bool,
    stamp_ns: int,
    episode: int,
    step: int,
) -> dict:
    names = list(keypoints)
    return {
        "header": header_fields(stamp_ns, "world"),
        "episode": int(episode),
        "step": int(step),
        "keypoint_names": names,
        "keypoints": np.asarray([keypoints[n] for n in names], dtype=np.float64).reshape(-1).tolist(),
        "progress": float(progress),
        "stage": int(stage),
        "stage_name": stage_name,
        "success": bool(success),
    }


def sim_ground_truth_from_msg(msg: Any) -> dict[str, Any]:
    names = list(msg.keypoint_names)
    points = np.asarray(msg.keypoints, dtype=np.float64).reshape(len(names), 3)
    return {
        "keypoints": {n: points[i] for i, n in enumerate(names)},
        "progress": float(msg.progress),
        "stage": int(msg.stage),
        "stage_name": str(msg.stage_name),
        "success": bool(msg.success),
    }


def to_ros(type_name: str, fields: Mapping[str, Any]) -> Any:
    """Build an rclpy message of ``type_name`` (e.g. ``"flora_msgs/msg/FlowState"``) from a fields dict."""
    msg = ros_message_class(type_name)()
    _assign(msg, fields)
    return msg


def ros_message_class(type_name: str) -> type:
    """The generated Python class of ``pkg/msg/Type`` (needs the package built; see ``build``)."""
    import importlib

    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv"):
        raise ValueError(f"not a ROS interface type name: {type_name!r} (expected 'pkg/msg/Type')")
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    try:
        return getattr(module, parts[2])
    except AttributeError:
        raise ValueError(f"{parts[0]}.{parts[1]} has no type {parts[2]!r}") from None


def _assign(msg: Any, fields: Mapping[str, Any]) -> None:
    for name, value in fields.items():
        if isinstance(value, Mapping):
            _assign(getattr(msg, name), value)
            continue
        if isinstance(value, list | tuple) and value and isinstance(value[0], Mapping):
            value = [_nested(msg, name, item) for item in value]  # a sequence of messages
        current = getattr(msg, name)
        if isinstance(current, array.array):
            value = array.array(current.typecode, value)
        elif isinstance(current, bytes | bytearray):
            value = bytes(value)
        setattr(msg, name, value)


def _nested(msg: Any, field_name: str, fields: Mapping[str, Any]) -> Any:
    """One element of a message-sequence field, built from its fields dict."""
    field_type = msg.get_fields_and_field_types()[field_name]  # e.g. "sequence<sensor_msgs/Image>"
    inner = field_type.split("<", 1)[1].split(",", 1)[0].rstrip(">") if "<" in field_type else field_type
    inner = inner.split("[", 1)[0]
    package, _, name = inner.partition("/")
    element = ros_message_class(f"{package}/msg/{name}")()
    _assign(element, fields)
    return element


def fields_of(msg: Any) -> Any:
    """A message (rclpy or mcap-decoded) as plain dicts and lists, recursively."""
    if isinstance(msg, str | bytes | int | float | bool) or msg is None:
        return msg
    if isinstance(msg, array.array | np.ndarray | list | tuple):
        return [fields_of(v) for v in msg]
    slots = getattr(msg, "__slots__", None)
    names = (
        [s.lstrip("_") for s in slots if s != "_check_fields"]
        if slots
        else [k for k in vars(msg) if not k.startswith("_")]
    )
    return {n: fields_of(getattr(msg, n)) for n in names}
