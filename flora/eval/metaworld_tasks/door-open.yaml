task: door-open
description: >
  A door on a fixed frame stands closed in front of the robot. Move the gripper to the door's
  handle and swing the door open about its hinge.
# A task the harness was never tuned on: no code for it, only this file. The RoIs come from the
# scene (object = the hinged door, target = the static frame and lock); the reach wording follows
# the rule every spec here follows (a reaching subtask names the gripper and the object only).
rois: [gripper, object, target]
subtasks:
  - name: reach
    description: "move the gripper to the handle of the object, the door"
  - name: swing
    description: "pull the object open about its hinge on the target with the gripper"
  - name: opened
    description: "the object is swung open"
