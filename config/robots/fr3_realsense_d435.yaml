# A Franka Research 3 through franka_ros2 (Jazzy) and a RealSense D435 through realsense2_camera, on one PC.
# Check the PC against this file with `flora doctor --config config/robots/fr3_realsense_d435.yaml`,
# run the loop with `flora launch launch_scripts/graphs/robot_realtime.yaml --robot <this file>`.
# Every section is checked by the dataclass its node uses (flora/robot/config.py says which).
name: fr3_realsense_d435
description: FR3 + Franka Hand, franka_ros2 Cartesian impedance controller; RealSense D435 looking at the table
profile: franka_ros2          # the bridge's real-arm profile (flora/robot/profile.py)
gripper: franka_action        # franka_gripper's Move/Grasp actions (needs franka_ros2 sourced); `none`: no hand
clock_mode: realtime
control_rate_hz: 10.0         # learner actions per second (SERL runs the Franka at 10 Hz)
base_frame_id: fr3_link0      # frame of the equilibrium pose the controller expects

camera:                       # realsense2_camera with align_depth.enable:=true (RealSense ROS 2 4.x names)
  color: /camera/camera/color/image_raw
  depth: /camera/camera/aligned_depth_to_color/image_raw    # 16UC1, millimetres
  camera_info: /camera/camera/color/camera_info
  reliability: best_effort    # the driver publishes sensor data best-effort
  intrinsics: camera_info     # intrinsics come from the driver's camera_info (its factory calibration)
  rate_hz: 30.0               # rgb_camera.color_profile 640x480x30 and the matching depth profile

driver:                       # franka_ros2: change equilibrium_pose to the topic your impedance controller reads
  equilibrium_pose: /cartesian_impedance_controller/equilibrium_pose
  current_pose: /franka_robot_state_broadcaster/current_pose
  joint_states: /joint_states
  current_pose_rate_hz: 50.0  # minimum expected (the broadcasters publish at the controller manager's rate)
  joint_states_rate_hz: 50.0
  pose_stamp_tolerance_s: 0.05 # the driver stamps poses itself: pair each camera frame with the nearest pose

limits:                       # metres / radians in fr3_link0; measure the table and the free space of your cell
  workspace_low: [0.30, -0.30, 0.0]
  workspace_high: [0.70, 0.30, 0.45]
  table_height: 0.0           # the base stands on the table top
  table_clearance: 0.01       # targets stay 1 cm above it (fingertips are below the TCP: set this for your tool)
  max_step_translation: 0.02  # per command, from the measured pose
  max_step_rotation: 0.2
  max_translation_speed: 0.25 # m/s lead over the measured pose
  max_command_rate_hz: 20.0
  watchdog_timeout_s: 0.2     # no valid action for 200 ms: hold

home:
  position: [0.45, 0.0, 0.35]
  quaternion: [1.0, 0.0, 0.0, 0.0]   # gripper pointing down (FR3 default flange orientation)
  tolerance_m: 0.01
  tolerance_rad: 0.1
  timeout_s: 30.0

franka_gripper:
  action_namespace: /fr3_gripper
  open_width: 0.08
  force: 20.0

reward:                       # set per task, e.g. with --set potential.artifact=... or here
  artifact: ""
  roi_spec: ""
  confirm_success: false      # true: a success counts only in the program's last stage (set it with a classifier)

success:                      # where the sparse reward R comes from (flora/robot/success.py for the trade-offs)
  source: operator_topic      # a person publishes std_msgs/Bool true on /flora/operator/success
  dwell_s: 1.0                # for potential_dwell
  classifier_frames: 1        # for classifier: its score over the threshold on this many images in a row

reset:
  mode: hardware              # go home through the bridge, then wait for /flora/operator/ready
  ready_timeout_s: 300.0
  go_home_timeout_s: 60.0
