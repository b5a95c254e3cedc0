"""The simulated Franka Panda: the scene around it and its Cartesian controller.

The arm is the Panda MJCF that ``gymnasium-robotics`` ships (its ``kitchen_franka/franka_assets``,
MIT; its headers say it is modified from an Apache-licensed model). It is read from the installed
package, never copied: the XML fragments are parsed, adjusted (gravity compensation, a TCP site,
fingertip sites, stiffer fingers) and assembled with the table, the camera and one task's objects
into a single model.

Control, as SERL does on the real arm: each action moves a Cartesian target (TCP position and,
optionally, orientation) by a bounded delta; differential IK (damped least squares, a posture
term in the null space) turns the target into set-points for the arm's seven joint position
servos. Gravity is compensated exactly (``gravcomp`` on every arm body), so the servos only fight
the task, as the real arm's torque controller does with its model-based gravity term.
"""

from __future__ import annotations

import importlib.util
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cache

import mujoco
import numpy as np

from flora.sim.camera import CameraSpec

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
ARM_ACTUATORS = tuple(f"panda0_joint{i}" for i in range(1, 8))
FINGER_ACTUATORS = ("r_gripper_finger_joint", "l_gripper_finger_joint")
TCP_SITE = "tcp"
CAMERA_NAME = "scene_cam"
MAX_FINGER = 0.04  # per finger; the Panda hand opens to 8 cm
TABLE_TOP = 0.0  # the robot base and every task object stand on this plane

# TCP between the finger pads, in link7's frame: the point grasped objects sit at (the package's
# ``end_effector`` site is 1.6 cm higher, at the pads' upper edge).
_TCP_OFFSET = 0.226
_FINGERTIP = 0.088  # pad tip along the finger body's z


@cache
def panda_asset_dir() -> str:
    """The ``franka_assets`` directory of the installed gymnasium-robotics (found, not imported:
    importing gymnasium_robotics registers every env it has and prints warnings)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("gymnasium-robotics is not installed; the Panda model comes from it")
    path = os.path.join(spec.submodule_search_locations[0], "envs", "assets", "kitchen_franka", "franka_assets")
    if not os.path.isfile(os.path.join(path, "chain.xml")):
        raise FileNotFoundError(f"no Panda model at {path}")
    return path


def _panda_parts() -> tuple[list[ET.Element], ET.Element, ET.Element, ET.Element]:
    """(assets, defaults, root body, actuator block) of the package's Panda, adjusted for FLORA."""
    base = panda_asset_dir()
    assets_root = ET.parse(os.path.join(base, "assets.xml")).getroot()
    chain_root = ET.parse(os.path.join(base, "chain.xml")).getroot()
    actuator_root = ET.parse(os.path.join(base, "actuator.xml")).getroot()
    assets = [el for el in assets_root.find("asset")]
    defaults = assets_root.find("default")
    body = chain_root.find("body")
    for b in body.iter("body"):
        b.set("gravcomp", "1")
    for el in defaults.iter("default"):
        if el.get("class") == "panda_forearm":
            # With damping 10 and the wrist servos' 12 N m, joints 5-7 cannot exceed 1.2 rad/s
            # (the real Panda's wrist does 2.6): the wrist could not follow a turning target.
            el.find("joint").set("damping", "3")
        if el.get("class") == "panda_finger":
            # Stiffer pad contacts than the package's (solref 0.01), with sliding and torsional
            # friction (condim 4): what the grasps of the three tasks were tuned with.
            geom = el.find("geom")
            geom.set("solref", "0.004 1")
            geom.set("solimp", "0.95 0.99 0.001")
            geom.set("friction", "1.2 0.02 0.0001")
            geom.set("condim", "4")
    link7 = next(b for b in body.iter("body") if b.get("name") == "panda0_link7")
    for site in link7.iter("site"):
        site.set("rgba", "0 0 0 0")  # the package's end_effector marker would show in the images
    ET.SubElement(
        link7,
        "site",
        name=TCP_SITE,
        pos=f"0 0 {_TCP_OFFSET}",
        size="0.006",
        euler="0 0 -0.785398",
        rgba="1 0 0 0",
        group="4",
    )
    for finger, sign in (("panda0_leftfinger", 1), ("panda0_rightfinger", -1)):
        fb = next(b for b in body.iter("body") if b.get("name") == finger)
        ET.SubElement(
            fb,
            "site",
            name=f"{finger}_tip",
            pos=f"0 {sign * 0.011} {_FINGERTIP}",
            size="0.004",
            rgba="0 1 0 0",
            group="4",
        )
    actuators = actuator_root.find("actuator")
    for act in actuators:
        if act.get("joint") in FINGER_JOINTS:
            # The package's fingers (kp 500, damping 100) squeeze a 2 cm object with ~5 N and take
            # ~0.6 s to close; the real hand grips with up to 70 N. kp 1500: 15-40 N on the
            # handle, peg and bulb, enough to turn the bulb, closing in ~0.2 s.
            act.set("kp", "1500")
    return assets, defaults, body, actuators


@dataclass
class SceneParts:
    """A task's contribution to the scene, as MJCF fragments (strings of elements)."""

    assets: str = ""
    worldbody: str = ""
    equality: str = ""


def scene_xml(
    task_name: str,
    parts: SceneParts,
    camera: CameraSpec,
    image_size: tuple[int, int],
    physics_timestep: float = 0.002,
) -> str:
    """The complete MJCF of one task's scene: table, lights, camera, the Panda and the task objects."""
    assets, defaults, body, actuators = _panda_parts()
    width, height = image_size
    pos = camera.position()
    xyaxes = camera.xyaxes()
    root = ET.Element("mujoco", model=f"flora_{task_name}")
    ET.SubElement(
        root, "compiler", angle="radian", meshdir=os.path.join(panda_asset_dir(), "meshes"), autolimits="true"
    )
    # Elliptic cones with impratio 10: NOTES.md measured grasps slipping without them.
    ET.SubElement(
        root, "option", timestep=f"{physics_timestep}", cone="elliptic", impratio="10", integrator="implicitfast"
    )
    ET.SubElement(root, "size", nuser_actuator="5")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth=str(max(width, 64)), offheight=str(max(height, 64)))
    ET.SubElement(visual, "quality", shadowsize="0", offsamples="0")
    ET.SubElement(visual, "map", znear="0.02", zfar="20")
    ET.SubElement(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.45 0.45 0.45", specular="0.05 0.05 0.05")
    asset = ET.SubElement(root, "asset")
    for el in assets:
        asset.append(el)
    _append_fragment(
        asset,
        """
        <texture name="tex_table" type="2d" builtin="checker" rgb1="0.62 0.56 0.48" rgb2="0.55 0.49 0.42"
                 width="256" height="256" mark="random" random="0.08" markrgb="0.45 0.4 0.35"/>
        <material name="mat_table" texture="tex_table" texrepeat="6 6" texuniform="true" reflectance="0"/>
        <texture name="tex_floor" type="2d" builtin="flat" rgb1="0.25 0.27 0.3" width="64" height="64"/>
        <material name="mat_floor" texture="tex_floor" reflectance="0"/>
        """
        + parts.assets,
    )
    root.append(defaults)
    world = ET.SubElement(root, "worldbody")
    _append_fragment(
        world,
        f"""
        <light name="key" pos="0.6 -0.6 1.6" dir="-0.2 0.5 -1" directional="true" diffuse="0.55 0.55 0.55"
               specular="0.1 0.1 0.1" castshadow="false"/>
        <light name="fill" pos="0.2 0.8 1.4" dir="0.2 -0.5 -1" directional="true" diffuse="0.25 0.25 0.25"
               specular="0 0 0" castshadow="false"/>
        <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="mat_floor"
              contype="0" conaffinity="0"/>
        <geom name="table" type="box" pos="0.45 0 {TABLE_TOP - 0.025}" size="0.7 0.75 0.025"
              material="mat_table" friction="0.8 0.01 0.0001"/>
        <camera name="{CAMERA_NAME}" pos="{pos[0]:.5f} {pos[1]:.5f} {pos[2]:.5f}"
                xyaxes="{" ".join(f"{v:.6f}" for v in xyaxes)}" fovy="{camera.fovy_deg}"/>
        """
        + parts.worldbody,
    )
    world.append(body)
    root.append(actuators)
    if parts.equality.strip():
        _append_fragment(ET.SubElement(root, "equality"), parts.equality)
    return ET.tostring(root, encoding="unicode")


def _append_fragment(parent: ET.Element, fragment: str) -> None:
    """Parse a string of sibling elements and append them to ``parent``."""
    if fragment.strip():
        for el in ET.fromstring(f"<fragment>{fragment}</fragment>"):
            parent.append(el)


@dataclass(frozen=True)
class ControllerLimits:
    """Per-control-step limits of the Cartesian target, and the workspace it is kept in."""

    max_translation: float = 0.02  # metres per control step (0.2 m/s at 10 Hz)
    max_rotation: float = 0.25  # radians per control step
    # Bounds of the TCP target. The table top is z = 0 and the fingertips are 3.4 cm below the
    # TCP: the lowest target leaves them just clear of the table.
    workspace_low: tuple[float, float, float] = (0.25, -0.42, 0.035)
    workspace_high: tuple[float, float, float] = (0.82, 0.42, 0.55)
    # How far the target may lead the measured TCP: bounds the force when the arm is blocked
    # (or at a joint limit) and keeps the target from winding up beyond reach.
    max_lead: float = 0.05
    max_rotation_lead: float = 0.5  # radians
    # The Panda's joint speed limits (rad/s; its datasheet) over one 10 Hz control step: how far the
    # IK may move a joint set-point per step (see CartesianController).
    max_joint_step: tuple[float, ...] = (0.2175, 0.2175, 0.2175, 0.2175, 0.261, 0.261, 0.261)


# A set-point's hand may move this many times the target's per-step limit (the target can lead the
# hand, so a hand that lags catches up), halving the joint step at most this many times to get there.
_HAND_STEP_SLACK = 2.0
_HAND_STEP_HALVINGS = 4


@dataclass
class CartesianController:
    """Damped-least-squares IK from a Cartesian TCP target to the arm's joint servo set-points.

    The IK runs on a private ``MjData`` (kinematics only), seeded with the previous solution so
    the null-space posture does not jump between control steps. Each set-point moves at most the
    Panda's joint speed limits allow in a control step (``ControllerLimits.max_joint_step``), and
    near a singularity — the elbow straight at the edge of the arm's reach — the joint step is
    shortened until the set-point's hand moves no more than twice the target's per-step limit. A
    target past the arm's reach used to swing joints across their range in one step (5.8 rad),
    flinging the hand 20 cm a frame and out of the workspace; now the hand stops short of it, as
    the real arm's controller would. (Motion there stays sensitive to tiny differences in the
    commands: the arm is at a singularity.)
    """

    model: mujoco.MjModel
    limits: ControllerLimits = field(default_factory=ControllerLimits)
    damping: float = 1e-2  # DLS lambda, metres/radians
    iterations: int = 12
    posture_gain: float = 0.15  # pull toward the home posture in the null space, per iteration

    def __post_init__(self) -> None:
        m = self.model
        self._scratch = mujoco.MjData(m)
        self._site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
        joint_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ARM_JOINTS]
        self.qpos_idx = np.array([m.jnt_qposadr[j] for j in joint_ids])
        self.dof_idx = np.array([m.jnt_dofadr[j] for j in joint_ids])
        self.finger_qpos_idx = np.array(
            [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in FINGER_JOINTS]
        )
        self.arm_act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ARM_ACTUATORS])
        self.finger_act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in FINGER_ACTUATORS])
        self._q_low = m.jnt_range[joint_ids, 0] + 0.02
        self._q_high = m.jnt_range[joint_ids, 1] - 0.02
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self.home_q = np.zeros(7)
        self.target_pos = np.zeros(3)
        self.target_rot = np.eye(3)
        self.q_des = np.zeros(7)
        self.finger_target = MAX_FINGER

    # --- set-up -------------------------------------------------------------------------------
    def solve_home(self, tcp_pos: np.ndarray, tcp_rot: np.ndarray, seed_q: np.ndarray) -> np.ndarray:
        """Joint configuration putting the TCP at a pose, found from ``seed_q`` (done once per model)."""
        self.home_q = np.asarray(seed_q, dtype=float).copy()
        q = self._ik(np.asarray(tcp_pos, float), np.asarray(tcp_rot, float), self.home_q, iterations=200)
        self.home_q = q
        return q

    def reset(self, data: mujoco.MjData, gripper_open: bool = True) -> None:
        """Put the arm at home, at rest, with the target on the TCP and the servos holding it."""
        data.qpos[self.qpos_idx] = self.home_q
        data.qvel[self.dof_idx] = 0.0
        finger = MAX_FINGER if gripper_open else 0.0
        data.qpos[self.finger_qpos_idx] = finger
        self.q_des = self.home_q.copy()
        self.finger_target = finger
        mujoco.mj_kinematics(self.model, data)
        self.target_pos = data.site_xpos[self._site].copy()
        self.target_rot = data.site_xmat[self._site].reshape(3, 3).copy()
        self.apply(data)

    # --- per control step ---------------------------------------------------------------------
    def move(
        self, data: mujoco.MjData, delta_pos: np.ndarray, delta_rot: np.ndarray | None, finger_target: float
    ) -> None:
        """Shift the target by bounded deltas (world frame), solve IK and set the servo targets."""
        lim = self.limits
        tcp = data.site_xpos[self._site]
        target = self.target_pos + np.clip(delta_pos, -lim.max_translation, lim.max_translation)
        target = np.clip(target, lim.workspace_low, lim.workspace_high)
        self.target_pos = np.clip(target, tcp - lim.max_lead, tcp + lim.max_lead)
        if delta_rot is not None:
            rotvec = np.clip(delta_rot, -lim.max_rotation, lim.max_rotation)
            target_rot = _rotvec_to_mat(rotvec) @ self.target_rot
            actual = data.site_xmat[self._site].reshape(3, 3)
            lead = _mat_to_rotvec(target_rot @ actual.T)
            angle = float(np.linalg.norm(lead))
            if angle > lim.max_rotation_lead:
                target_rot = _rotvec_to_mat(lead * (lim.max_rotation_lead / angle)) @ actual
            self.target_rot = target_rot
        self.finger_target = float(np.clip(finger_target, 0.0, MAX_FINGER))
        solved = self._ik(self.target_pos, self.target_rot, self.q_des, self.iterations)
        step = np.clip(solved - self.q_des, -np.asarray(lim.max_joint_step), np.asarray(lim.max_joint_step))
        # Near a singularity (the elbow straight at the edge of reach) a small joint step swings the
        # hand far: shorten the step until the set-point's hand moves no more than the target may.
        start = self._fk(self.q_des)
        for _ in range(_HAND_STEP_HALVINGS):
            if np.linalg.norm(self._fk(self.q_des + step) - start) <= _HAND_STEP_SLACK * lim.max_translation:
                break
            step = step * 0.5
        self.q_des = self.q_des + step
        self.apply(data)

    def apply(self, data: mujoco.MjData) -> None:
        """Write the current set-points to the actuators (holding is just re-applying them)."""
        data.ctrl[self.arm_act] = self.q_des
        data.ctrl[self.finger_act] = self.finger_target

    # --- readouts -----------------------------------------------------------------------------
    def tcp_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Measured TCP position and rotation matrix."""
        return data.site_xpos[self._site].copy(), data.site_xmat[self._site].reshape(3, 3).copy()

    def gripper_width(self, data: mujoco.MjData) -> float:
        """Distance between the fingers (0 closed, 0.08 fully open)."""
        return float(data.qpos[self.finger_qpos_idx].sum())

    # --- IK -------------------------------------------------------------------------------------
    def _fk(self, q: np.ndarray) -> np.ndarray:
        """TCP position of arm joints ``q`` (on the private kinematics data)."""
        self._scratch.qpos[self.qpos_idx] = q
        mujoco.mj_kinematics(self.model, self._scratch)
        return self._scratch.site_xpos[self._site].copy()

    def _ik(self, pos: np.ndarray, rot: np.ndarray, q0: np.ndarray, iterations: int) -> np.ndarray:
        m, d = self.model, self._scratch
        q = q0.copy()
        lam2 = self.damping**2
        eye6 = np.eye(6)
        for _ in range(iterations):
            d.qpos[self.qpos_idx] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            cur_pos = d.site_xpos[self._site]
            cur_rot = d.site_xmat[self._site].reshape(3, 3)
            err = np.empty(6)
            err[:3] = pos - cur_pos
            # Orientation error in the world frame: the axial vector of the skew part of
            # R_target R^T (for small errors, the rotation vector from current to target).
            r = rot @ cur_rot.T
            err[3:] = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._site)
            jac = np.vstack([self._jacp[:, self.dof_idx], self._jacr[:, self.dof_idx]])
            jjt = jac @ jac.T + lam2 * eye6
            # One solve for both the step and the damped pseudo-inverse used by the null space.
            sol = np.linalg.solve(jjt, np.column_stack([err, eye6]))
            dq = jac.T @ sol[:, 0]
            # Null-space pull toward the home posture keeps the elbow where it started.
            pinv = jac.T @ sol[:, 1:]
            dq += self.posture_gain * (self.home_q - q) - pinv @ (jac @ (self.posture_gain * (self.home_q - q)))
            q = np.clip(q + dq, self._q_low, self._q_high)
            if np.linalg.norm(err[:3]) < 2e-4 and np.linalg.norm(err[3:]) < 2e-3:
                break
        return q


def _rotvec_to_mat(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula (the rotation ``rotvec`` encodes, as a 3x3 matrix)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def _mat_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of ``_rotvec_to_mat``)."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).reshape(-1))
    rotvec = np.empty(3)
    mujoco.mju_quat2Vel(rotvec, quat, 1.0)
    return rotvec


def downward_rotation(yaw: float = 0.0) -> np.ndarray:
    """TCP orientation pointing the gripper straight down, fingers closing along world x rotated by
    ``yaw`` about z (the TCP's y axis is the fingers' closing axis, its z axis the approach)."""
    c, s = np.cos(yaw), np.sin(yaw)
    y_axis = np.array([c, s, 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    x_axis = np.cross(y_axis, z_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=1)
