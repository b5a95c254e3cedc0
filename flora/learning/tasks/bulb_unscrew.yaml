task: bulb_unscrew
description: >
  A bulb is screwed into a socket on the table. Grasp the bulb, turn it counter-clockwise through
  more than one full turn (regrasping between partial turns) until it comes free of the thread,
  then carry it clear of the socket and place it upright on the table.
# gripper: the robot's fingers and hand; bulb: the bulb; socket: the socket (fixed).
# Names as in the sim's RoI spec (`flora roi from-sim --task bulb_unscrew`).
rois: [gripper, bulb, socket]
subtasks:
  - name: reach_bulb
    description: "move the open gripper to the bulb and close it on the bulb"
  - name: unscrew
    description: "turn the bulb counter-clockwise in the socket, rising slowly out of it, until free"
  - name: carry_bulb
    description: "lift the free bulb and move it clear of the socket"
  - name: placed
    description: "the bulb stands on the table, released by the gripper, away from the socket"
