# The FLORA loop on a robot PC, in realtime: camera → roi → tracker → potential → success → reward → learner →
# franka_bridge → the arm's driver. The arm and the camera are not in this graph: their drivers
# (franka_ros2, realsense2_camera) run on their own. Everything specific to a setup — topic names, limits,
# home pose, rates, reward artifact, success source, reset mode — comes from a robot config:
#   flora doctor --config config/robots/fr3_realsense_d435.yaml
#   flora launch launch_scripts/graphs/robot_realtime.yaml --robot config/robots/fr3_realsense_d435.yaml \
#       --set potential.artifact=reward.yaml --set reward.artifact=reward.yaml --set roi.roi_spec=task.roi.yaml --set tracker.roi_spec=task.roi.yaml
# (--set wins over the robot config, which wins over the values below). config/robots/sim_realtime.yaml
# adds sim_franka to the graph as the stand-in for the arm and camera.
name: robot_realtime
nodes:
  - name: franka_bridge
    module: flora_nodes.franka_bridge
    parameters: {profile: franka_ros2, clock_mode: realtime}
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
    parameters: {task: box_open, run_dir: runs/learner_robot, max_env_steps: 12000, roi_names: [gripper, handle, box],
                 clock_mode: realtime, control_rate_hz: 10.0, reset_mode: hardware}
