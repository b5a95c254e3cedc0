# Output of the symbolic potential program phi(o_t, o_0; theta) for one frame.
std_msgs/Header header
uint32 episode
uint32 step
float64 potential
int32 stage
# False when the program failed on this frame (error says why); potential then holds the last valid value.
bool valid
string error
