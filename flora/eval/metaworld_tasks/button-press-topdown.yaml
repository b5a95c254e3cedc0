task: button-press-topdown
description: >
  A box on the table carries a button on its top. Move the gripper above the button and press it
  straight down into the box.
# RoIs from the scene (flora.sim.metaworld_env.scene_rois): gripper = the hand and its fingers,
# object = the moving button, target = the static box holding it.
rois: [gripper, object, target]
subtasks:
  - name: reach
    description: "move the gripper above the object, the button"
  - name: press
    description: "push the object down into the target with the gripper"
  - name: pressed
    description: "the object is pressed down into the target"
