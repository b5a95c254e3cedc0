# The whole FLORA loop against the simulated Franka, in lockstep (deterministic, faster than
# real time): camera → roi → tracker → potential → reward → learner → franka_bridge → sim_franka.
# Paths (RoI spec, reward artifact, run directory) are set per run, e.g. by `flora demo` or with
#   flora launch launch_scripts/graphs/sim_lockstep.yaml --set roi.roi_spec=... --set tracker.roi_spec=... --set ...
name: sim_lockstep
nodes:
  - name: sim_franka
    module: flora_nodes.sim_franka
    parameters: {task: box_open, variant: default, clock_mode: lockstep, image_size: 224}
  - name: franka_bridge
    module: flora_nodes.franka_bridge
    parameters: {clock_mode: lockstep}
  - name: camera
    module: flora_nodes.camera
    parameters: {reliability: reliable}
  - name: roi
    module: flora_nodes.roi
    parameters: {roi_spec: ""}
  - name: tracker
    module: flora_nodes.tracker
    parameters: {roi_spec: "", roi_source: topic}
  - name: potential
    module: flora_nodes.potential
    parameters: {artifact: ""}
  - name: reward
    module: flora_nodes.reward
    parameters: {artifact: ""}
  - name: learner
    module: flora_nodes.learner
    main: true
    parameters: {task: box_open, variant: default, run_dir: runs/learner, max_env_steps: 12000,
                 roi_names: [gripper, handle, box]}
