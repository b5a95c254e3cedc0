# PBRS-MS shaped reward for the transition that ends at this frame.
std_msgs/Header header
uint32 episode
uint32 step
# R'_t = env_reward + local_pbrs + global_ms
float64 reward
float64 env_reward
float64 local_pbrs
float64 global_ms
int32 milestone
float64 potential
int32 stage
bool success
bool done
