# Privileged simulator state, published on /sim/ground_truth/ topics for benchmarks, tests and
# oracle baselines only: never an input of the reward or the policy.
std_msgs/Header header
uint32 episode
uint32 step
# Named keypoints on the gripper and the task objects, world frame, metres: three values each.
string[] keypoint_names
float64[] keypoints
# Task progress in [0, 1] (1 exactly on success).
float64 progress
# Furthest stage of the task reached this episode, and its name.
int32 stage
string stage_name
bool success
