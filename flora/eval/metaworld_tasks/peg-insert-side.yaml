task: peg-insert-side
description: >
  A peg lies on the table beside a box with a hole in its side. Grasp the peg, carry it to the
  hole and push it sideways into the hole.
# object = the peg (free), target = the static box with the hole.
rois: [gripper, object, target]
subtasks:
  - name: grasp
    description: "move the gripper to the object, the peg, and close it on the object"
  - name: carry
    description: "lift the object and carry it to the hole in the target"
  - name: insert
    description: "push the object sideways into the target's hole"
  - name: inserted
    description: "the object is inside the target"
