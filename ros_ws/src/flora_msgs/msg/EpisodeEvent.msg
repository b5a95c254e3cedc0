uint8 START=0
uint8 END=1
std_msgs/Header header
uint32 episode
uint8 event
# Meaningful on END.
bool success
string task
string variant
int64 seed
