task: peg_insert
description: >
  A peg lies on the table next to a block with a tight hole (a few millimetres of clearance).
  Grasp the peg, carry it above the hole, align it and insert it down into the hole to the
  required depth.
# gripper: the robot's fingers and hand; peg: the peg; fixture: the block with the hole (fixed).
# Names as in the sim's RoI spec (`flora roi from-sim --task peg_insert`).
rois: [gripper, peg, fixture]
subtasks:
  - name: reach_peg
    description: "move the open gripper to the peg and close it on the peg"
  - name: carry_peg
    description: "lift the peg and carry it until it is above the fixture's hole, aligned with it"
  - name: insert
    description: "lower the peg into the fixture's hole"
  - name: inserted
    description: "the peg is inside the fixture's hole to the required depth"
