uint8 START=0
uint8 END=1
# START: the episode begins with the first camera frame stamped at or after header.stamp, so every
# node assigns frames to episodes exactly, however the event and the frames interleave on the wire.
# END: header.stamp is the episode's last frame.
std_msgs/Header header
uint32 episode
uint8 event
# Meaningful on END.
bool success
string task
string variant
int64 seed
