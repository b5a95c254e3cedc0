# The stand-in for a robot PC: sim_franka in realtime mode behind the same interfaces as the real arm and
# camera (RealSense encodings bgr8 + 16UC1 millimetres, best-effort camera, no sim success signal: the
# `success` node is the only source of R). `flora doctor --config config/robots/sim_realtime.yaml` against
# a running sim passes the topic checks; `flora launch launch_scripts/graphs/robot_realtime.yaml --robot
# config/robots/sim_realtime.yaml --set ...` runs the whole realtime loop on it.
name: sim_realtime
description: simulated Franka (box_open) and its RGB-D camera, realtime at 10 Hz
profile: sim
gripper: joint_command
clock_mode: realtime
control_rate_hz: 5.0          # slower than the camera, as on hardware: frames between actions are skipped

camera:
  reliability: best_effort
  intrinsics: camera_info
  rate_hz: 10.0

driver:
  current_pose_rate_hz: 10.0
  joint_states_rate_hz: 10.0
  pose_stamp_tolerance_s: 0.0 # the sim stamps poses with the camera frame's stamp: pair exactly

limits:
  workspace_low: [0.25, -0.35, 0.0]
  workspace_high: [0.75, 0.35, 0.45]
  table_height: 0.0           # the sim's table top
  table_clearance: 0.0
  watchdog_timeout_s: 0.5     # above two control periods at 5 Hz: one late frame does not stop the arm

home:
  position: [0.42, 0.0, 0.30]
  quaternion: [0.7071067811865476, 0.7071067811865476, 0.0, 0.0]

reward:
  artifact: ""
  roi_spec: ""

success:
  source: operator_topic

reset:
  mode: sim                   # ResetEpisode; `hardware` exercises go_home + the operator's ready on the sim

extra_nodes:
  - name: sim_franka
    module: flora_nodes.sim_franka
    parameters: {task: box_open, variant: default, clock_mode: realtime, rate_hz: 10.0, image_size: 224,
                 color_encoding: bgr8, depth_encoding: 16UC1, publish_success: false}
