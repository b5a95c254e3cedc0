# The sparse task reward R of one frame: success as judged by the environment (the sim), an
# operator, a dwell on the final milestone, or a classifier (`source` names which).
std_msgs/Header header
uint32 episode
uint32 step
bool success
string source
