"""Topic names of the driver and camera interfaces, shared by the bridge, the sim and the camera node.

Defaults follow a RealSense ROS 2 driver (``realsense2_camera``, namespace ``/camera/camera``)
and franka_ros2 (the Cartesian impedance controller's equilibrium pose, the robot state
broadcaster's current pose, ``/joint_states``). The gripper takes a ``sensor_msgs/JointState``
command (finger opening in metres, the Isaac-Sim-style ``joint_command`` convention) in the sim
profile; the real arm's gripper goes through franka_gripper's actions (robot-PC profile).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CameraTopics:
    """Where RGB-D frames come from (a RealSense driver, the sim, or a bag)."""

    color: str = "/camera/camera/color/image_raw"
    depth: str = "/camera/camera/aligned_depth_to_color/image_raw"
    camera_info: str = "/camera/camera/color/camera_info"


@dataclass(frozen=True)
class DriverTopics:
    """The arm driver's interface: targets in, measured state out."""

    equilibrium_pose: str = "/cartesian_impedance_controller/equilibrium_pose"
    current_pose: str = "/franka_robot_state_broadcaster/current_pose"
    joint_states: str = "/joint_states"
    gripper_command: str = "/flora/gripper/joint_command"


@dataclass(frozen=True)
class FloraTopics:
    """The pipeline's own topics."""

    rgbd: str = "/flora/rgbd"
    action: str = "/flora/action"
    success: str = "/flora/success"
    episode_event: str = "/flora/episode_event"
    rois: str = "/flora/rois"
    flow: str = "/flora/flow"
    potential: str = "/flora/potential"
    reward: str = "/flora/reward"
    reset_service: str = "/flora/reset_episode"
    ground_truth: str = "/sim/ground_truth/state"
    estop: str = "/flora/estop"  # std_msgs/Bool: true latches the bridge's hold
    estop_clear: str = "/flora/estop/clear"  # std_srvs/Trigger: clears the latch while the e-stop reads false
    go_home: str = "/flora/bridge/go_home"  # std_srvs/Trigger: move to the home pose through the safety filter
    bridge_status: str = "/flora/bridge/status"  # std_msgs/String (JSON), latched: the bridge's state
    operator_success: str = "/flora/operator/success"  # std_msgs/Bool: the operator declares success


GRIPPER_JOINT_NAME = "gripper"
GRIPPER_MAX_WIDTH_M = 0.08  # Franka Hand: 8 cm between the fingers fully open
