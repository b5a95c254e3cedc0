# The whole FLORA loop in realtime against the simulated Franka in realtime mode, the stand-in for a real
# arm and camera: camera → roi → tracker → potential → success → reward → learner → franka_bridge → sim_franka.
# Everything runs on the wall clock, as on the robot PC:
# - the sim steps and renders at rate_hz whether or not actions come, and publishes the camera as a
#   RealSense ROS driver does (colour bgr8, aligned depth 16UC1 in millimetres, camera_info, best effort
#   on the robot); the camera node pairs them by stamp and forwards rgb8 + metric depth;
# - the sim does not publish success (publish_success: false): the `success` node is the only source of the
#   sparse reward R, here an operator's std_msgs/Bool on /flora/operator/success (source: operator_topic);
# - the learner ticks at control_rate_hz (slower than the camera: frames between two actions are skipped
#   and their rewards summed), pairs transitions by header stamp and logs per episode in episodes.csv how
#   many transitions it assembled and how many control steps found no new frame (frames_dropped);
# - the bridge runs its realtime profile: commands rate-limited, the watchdog holds the arm when actions stop.
# Paths (RoI spec, reward artifact, run directory) are set per run, e.g.
#   flora launch launch_scripts/graphs/sim_realtime.yaml --set roi.roi_spec=... --set tracker.roi_spec=... --set ...
name: sim_realtime
nodes:
  - name: sim_franka
    module: flora_nodes.sim_franka
    parameters: {task: box_open, variant: default, clock_mode: realtime, rate_hz: 10.0, image_size: 224,
                 color_encoding: bgr8, depth_encoding: 16UC1, publish_success: false}
  - name: franka_bridge
    module: flora_nodes.franka_bridge
    # Watchdog above two control periods of the learner (5 Hz): one late frame does not stop the arm.
    parameters: {clock_mode: realtime, limits.watchdog_timeout_s: 0.5}
  - name: camera
    module: flora_nodes.camera
    parameters: {reliability: best_effort, normalize: true}
  - name: roi
    module: flora_nodes.roi
    parameters: {roi_spec: ""}
  - name: tracker
    module: flora_nodes.tracker
    parameters: {roi_spec: "", roi_source: topic}
  - name: potential
    module: flora_nodes.potential
    parameters: {artifact: ""}
  - name: success
    module: flora_nodes.success
    parameters: {source: operator_topic}
  - name: reward
    module: flora_nodes.reward
    parameters: {artifact: ""}
  - name: learner
    module: flora_nodes.learner
    main: true
    parameters: {task: box_open, variant: default, run_dir: runs/learner_realtime, max_env_steps: 12000,
                 roi_names: [gripper, handle, box], clock_mode: realtime, control_rate_hz: 5.0,
                 pause_after_s: 1.0, frame_timeout_s: 10.0, reset_mode: sim}
