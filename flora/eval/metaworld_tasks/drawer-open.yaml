task: drawer-open
description: >
  A drawer sits closed in its case on the table. Move the gripper to the drawer's handle, hook it
  and pull the drawer out of the case.
# object = the drawer (it slides), target = the static case.
rois: [gripper, object, target]
subtasks:
  - name: reach
    description: "move the gripper to the handle of the object"
  - name: pull
    description: "pull the object out of the target with the gripper"
  - name: opened
    description: "the object is pulled out of the target"
