"""The fixed RGB-D camera: where it is, what its pixels mean, and an offscreen renderer for it.

Conventions (used everywhere in FLORA, sim and robot alike):

* images are row-major ``(H, W)``, row 0 at the top; pixel ``(u, v)`` is column ``u``, row ``v``
  and its centre sits at integer coordinates, so the principal point of a centred camera is
  ``((W - 1) / 2, (H - 1) / 2)``;
* depth is the z-distance along the optical axis in metres (what an RGB-D camera reports), not the
  Euclidean range; pixels that see nothing within the far clip read ``far``;
* extrinsics use the OpenCV camera frame (x right, y down, z forward). MuJoCo's camera frame is
  x right, y up, looking along -z, so the two differ by a flip of y and z.

The renderer reads colour and depth from one render pass (``mjr_readPixels`` fills both), which is
about half the cost of ``mujoco.Renderer`` rendering the scene once per modality. Shadows are off
and ``offsamples=0`` is set in the model (see ``franka.scene_xml``): NOTES.md measured them as the
dominant render cost on these machines.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import mujoco
import numpy as np

# MuJoCo camera axes -> OpenCV camera axes.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraSpec:
    """A camera on an orbit around a look-at point, the way the workspace camera is placed.

    The camera sits ``distance`` metres from ``lookat`` at ``elevation_deg`` above the horizontal,
    at ``azimuth_deg`` measured counter-clockwise (seen from above) from the world +x axis, and
    looks at ``lookat`` with the image's up direction as close to world +z as possible.
    """

    lookat: tuple[float, float, float] = (0.5, 0.0, 0.04)
    distance: float = 0.9
    azimuth_deg: float = -55.0
    elevation_deg: float = 50.0
    fovy_deg: float = 48.0

    def position(self) -> np.ndarray:
        """World position of the optical centre."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        offset = self.distance * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        return np.asarray(self.lookat, dtype=float) + offset

    def xyaxes(self) -> np.ndarray:
        """MuJoCo ``xyaxes`` (camera x and y axes in world coordinates, 6 numbers)."""
        forward = np.asarray(self.lookat, dtype=float) - self.position()
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return np.concatenate([right, up])

    def rotated(self, delta_azimuth_deg: float) -> CameraSpec:
        """The same camera moved around the workspace by ``delta_azimuth_deg`` (the view variants)."""
        return CameraSpec(
            self.lookat, self.distance, self.azimuth_deg + delta_azimuth_deg, self.elevation_deg, self.fovy_deg
        )


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (no distortion: the simulated camera has none)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> Intrinsics:
        """Intrinsics of a MuJoCo camera: ``fovy`` is the vertical field of view, pixels are square."""
        fy = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(width, height, fy, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int) -> np.ndarray:
    """4x4 pose of the camera in the world, OpenCV axes: ``p_world = T @ [p_cam, 1]``."""
    pose = np.eye(4)
    pose[:3, :3] = data.cam_xmat[camera_id].reshape(3, 3) @ _MJ_TO_CV
    pose[:3, 3] = data.cam_xpos[camera_id]
    return pose


def project(points_world: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(N, 2)`` (u, v) and depths ``(N,)`` of world points seen by the camera."""
    pts = np.atleast_2d(np.asarray(points_world, dtype=float))
    cam = (pts - pose[:3, 3]) @ pose[:3, :3]  # R^T (p - t), row-wise
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * cam[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * cam[:, 1] / z + intrinsics.cy
    return np.stack([u, v], axis=1), z


def backproject(uv: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray) -> np.ndarray:
    """World points ``(N, 3)`` of pixels ``(N, 2)`` with their depths ``(N,)`` (inverse of ``project``)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    z = np.asarray(depth, dtype=float).reshape(-1)
    cam = np.stack(
        [(uv[:, 0] - intrinsics.cx) * z / intrinsics.fx, (uv[:, 1] - intrinsics.cy) * z / intrinsics.fy, z], axis=1
    )
    return cam @ pose[:3, :3].T + pose[:3, 3]


class RgbdRenderer:
    """Offscreen RGB + depth rendering of one fixed camera of a model.

    One OpenGL context per renderer; it is made current before each render, so several renderers
    (several envs) can live in one process. Call ``close()`` (or let the env do it) to free it.
    """

    def __init__(
        self, model: mujoco.MjModel, camera: str, width: int, height: int, rgb: bool = True, depth: bool = True
    ) -> None:
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        if not (rgb or depth):
            raise ValueError("a renderer needs rgb, depth or both")
        self._model = model
        self.width, self.height = width, height
        self._want_rgb, self._want_depth = rgb, depth
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        # Reverse-Z depth map (as mujoco.Renderer uses): better precision far from the camera.
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self._camera.fixedcamid < 0:
            raise ValueError(f"model has no camera named {camera!r}")
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._zbuf = np.empty((height, width), dtype=np.float32)
        # Coefficients undoing the reverse-Z perspective projection (float32 like glFrustum).
        extent = model.stat.extent
        near = np.float32(model.vis.map.znear * extent)
        far = np.float32(model.vis.map.zfar * extent)
        c_coef = -(far + near) / (far - near)
        d_coef = -(np.float32(2) * far * near) / (far - near)
        self._c = float(np.float32(-0.5) * c_coef - np.float32(0.5))
        self._d = float(np.float32(-0.5) * d_coef)
        self.far = float(far)
        # Free the GL context at interpreter exit too: EGL torn down first makes the context's
        # own __del__ fail noisily.
        self._finalizer = weakref.finalize(self, _free, self._gl, self._context)

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(rgb (H, W, 3) uint8, depth (H, W) float32 metres)``; a modality not enabled is None."""
        if self._context is None:
            raise RuntimeError("render called after close()")
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self._model, data, self._option, self._perturb, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
        )
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(
            self._rgb if self._want_rgb else None, self._zbuf if self._want_depth else None, self._rect, self._context
        )
        rgb = depth = None
        if self._want_rgb:
            rgb = np.ascontiguousarray(self._rgb[::-1])  # OpenGL rows start at the bottom
        if self._want_depth:
            z = self._zbuf[::-1].astype(np.float64)
            depth = np.minimum(self._d / (z + self._c), self.far).astype(np.float32)
        return rgb, depth

    def close(self) -> None:
        """Free the OpenGL resources (idempotent)."""
        self._finalizer()
        self._context = None


def _free(gl: mujoco.GLContext, context: mujoco.MjrContext) -> None:
    gl.make_current()
    context.free()
    gl.free()
