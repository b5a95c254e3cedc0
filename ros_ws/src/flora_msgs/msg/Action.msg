# One control command from the learner, in the end-effector frame of the robot base.
std_msgs/Header header
uint32 episode
uint32 step
# End-effector delta: translation (x, y, z) in metres, optionally followed by rotation (rx, ry, rz) in radians.
float32[] delta
# Gripper command in [0, 1]: 0 open, 1 closed.
float32 gripper
