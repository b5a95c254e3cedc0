task: box_open
description: >
  A box stands on the table with a hinged lid. Move the gripper to the bar handle near the lid's
  front edge, grasp it, and rotate the lid up about its hinge (at the box's back top edge) until
  it is open past the threshold angle.
# gripper: the robot's fingers and hand; handle: the bar handle on its posts (moves with the lid);
# box: the box body with its lid. Names as in the sim's RoI spec (`flora roi from-sim --task box_open`).
rois: [gripper, handle, box]
subtasks:
  - name: reach_handle
    description: "move the open gripper to the lid's handle and close it on the handle"
  - name: open_lid
    description: "rotate the lid up about its hinge, the handle moving up and back in an arc"
  - name: opened
    description: "the lid is open past the threshold angle"
