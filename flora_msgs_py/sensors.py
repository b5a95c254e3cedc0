"""Standard ROS sensor and geometry messages ⇄ numpy: images, camera info, joint states, poses.

The field dicts follow the topics a RealSense driver and franka_ros2 publish, so the simulated
arm, bag recording and the real hardware share one format. Readers accept rclpy messages and
``mcap_ros2``-decoded objects alike.

Conventions: colour images are ``rgb8`` (``bgr8`` is read too); depth is ``32FC1`` in metres
(the sim) or ``16UC1`` in millimetres (RealSense); quaternions in poses are (x, y, z, w).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from flora_msgs_py.convert import header_fields

DEPTH_MM_PER_M = 1000.0


class PinholeIntrinsics(Protocol):
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


def rgb_image_fields(rgb: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"colour image must be (H, W, 3) uint8, got shape {rgb.shape}")
    h, w, _ = rgb.shape
    return {
        "header": header_fields(stamp_ns, frame_id), "height": h, "width": w, "encoding": "rgb8",
        "is_bigendian": 0, "step": 3 * w, "data": rgb.tobytes(),
    }


def depth_image_fields(depth_m: np.ndarray, stamp_ns: int, frame_id: str, encoding: str = "32FC1") -> dict:
    """Depth in metres as ``32FC1``, or as RealSense's ``16UC1`` millimetres (0 = no reading)."""
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise ValueError(f"depth image must be (H, W), got shape {depth_m.shape}")
    h, w = depth_m.shape
    if encoding == "32FC1":
        data, bytes_per_pixel = np.ascontiguousarray(depth_m, dtype="<f4").tobytes(), 4
    elif encoding == "16UC1":
        mm = np.where(np.isfinite(depth_m), np.round(depth_m * DEPTH_MM_PER_M), 0)
        data, bytes_per_pixel = np.clip(mm, 0, 65535).astype("<u2").tobytes(), 2
    else:
        raise ValueError(f"depth encoding must be 32FC1 or 16UC1, got {encoding!r}")
    return {
        "header": header_fields(stamp_ns, frame_id), "height": h, "width": w, "encoding": encoding,
        "is_bigendian": 0, "step": bytes_per_pixel * w, "data": data,
    }


def image_from_msg(msg: Any) -> np.ndarray:
    """sensor_msgs/Image → numpy: (H, W, 3) uint8 RGB for colour, (H, W) float32 metres for depth.

    Depth pixels without a reading (0 in ``16UC1``, NaN/0 in ``32FC1``) become NaN.
    """
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding)
    data = bytes(msg.data)
    big = bool(msg.is_bigendian)
    layouts = {"rgb8": ("u1", 3), "bgr8": ("u1", 3), "32FC1": ("f4", 1), "16UC1": ("u2", 1), "mono8": ("u1", 1)}
    if enc not in layouts:
        raise ValueError(f"unsupported image encoding {enc!r} (supported: {', '.join(layouts)})")
    kind, channels = layouts[enc]
    dtype = np.dtype(kind).newbyteorder(">" if big else "<")
    row_bytes = w * channels * dtype.itemsize
    step = int(msg.step) or row_bytes
    if step < row_bytes or len(data) < step * (h - 1) + row_bytes:
        raise ValueError(f"{enc} image {w}x{h}: {len(data)} bytes with step {step} is too short")
    rows = np.frombuffer(data, dtype=np.uint8)[: step * h].reshape(h, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels) if channels > 1 else (
        np.ascontiguousarray(rows).view(dtype).reshape(h, w))
    if enc == "bgr8":
        return np.ascontiguousarray(pixels[..., ::-1])
    if enc in ("rgb8", "mono8"):
        return pixels.copy()
    depth = pixels.astype(np.float32)
    if enc == "16UC1":
        depth = depth / DEPTH_MM_PER_M
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth


def camera_info_fields(intrinsics: PinholeIntrinsics, stamp_ns: int, frame_id: str) -> dict:
    k = intrinsics
    return {
        "header": header_fields(stamp_ns, frame_id), "height": int(k.height), "width": int(k.width),
        "distortion_model": "plumb_bob", "d": [0.0] * 5,
        "k": [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        "binning_x": 0, "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def intrinsics_from_camera_info(msg: Any) -> dict[str, float]:
    """fx, fy, cx, cy, width, height of a sensor_msgs/CameraInfo (raises when K is unset)."""
    k = [float(v) for v in msg.k]
    if len(k) != 9 or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"camera_info has no valid intrinsics (K = {k})")
    return {"fx": k[0], "fy": k[4], "cx": k[2], "cy": k[5], "width": int(msg.width), "height": int(msg.height)}


def joint_state_fields(names: Sequence[str], positions: Sequence[float], stamp_ns: int,
                       velocities: Sequence[float] = ()) -> dict:
    if len(names) != len(positions):
        raise ValueError(f"joint state: {len(names)} names but {len(positions)} positions")
    return {
        "header": header_fields(stamp_ns), "name": list(names),
        "position": [float(p) for p in positions], "velocity": [float(v) for v in velocities], "effort": [],
    }


def pose_stamped_fields(position: Sequence[float], quaternion_xyzw: Sequence[float], stamp_ns: int,
                        frame_id: str) -> dict:
    p = [float(v) for v in position]
    q = [float(v) for v in quaternion_xyzw]
    if len(p) != 3 or len(q) != 4:
        raise ValueError(f"pose needs 3 position and 4 quaternion values, got {len(p)} and {len(q)}")
    return {
        "header": header_fields(stamp_ns, frame_id),
        "pose": {"position": dict(zip("xyz", p, strict=True)), "orientation": dict(zip("xyzw", q, strict=True))},
    }


def pose_from_msg(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/PoseStamped (or Pose) → (position (3,), quaternion (x, y, z, w))."""
    pose = getattr(msg, "pose", msg)
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z], dtype=float), np.array([q.x, q.y, q.z, q.w], dtype=float)


def rgbd_frame_fields(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: PinholeIntrinsics, stamp_ns: int,
                      frame_id: str, depth_encoding: str = "32FC1") -> dict:
    """flora_msgs/RgbdFrame: colour, aligned depth and intrinsics sharing one stamp."""
    return {
        "header": header_fields(stamp_ns, frame_id),
        "color": rgb_image_fields(rgb, stamp_ns, frame_id),
        "depth": depth_image_fields(depth_m, stamp_ns, frame_id, depth_encoding),
        "camera_info": camera_info_fields(intrinsics, stamp_ns, frame_id),
    }
