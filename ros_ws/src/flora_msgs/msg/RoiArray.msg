# Regions of interest relocated on the first frame of an episode.
# header.stamp is the stamp of the camera frame the RoIs were found in.
std_msgs/Header header
uint32 episode
uint32 step
# One entry per RoI, in the order of the task's RoI spec.
string[] names
# Boxes as a flat array, four values per RoI: x, y, w, h in pixels of the colour image.
float32[] boxes
# Relocation confidence per RoI, in [0, 1].
float32[] scores
