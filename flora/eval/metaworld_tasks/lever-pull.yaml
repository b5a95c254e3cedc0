task: lever-pull
description: >
  A lever on a fixed base points toward the robot. Move the gripper under the lever's end and lift
  it, rotating the lever up about its axis.
# object = the lever arm (hinged), target = its static base.
rois: [gripper, object, target]
subtasks:
  - name: reach
    description: "move the gripper under the end of the object, the lever arm"
  - name: lift
    description: "lift the object up about its axle on the target with the gripper"
  - name: lifted
    description: "the object is up"
