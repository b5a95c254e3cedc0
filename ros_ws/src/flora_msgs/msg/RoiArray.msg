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
# How each RoI was found (e.g. "sift", "dinov2", "moves_with:gripper").
string[] methods
# Per RoI, the object's pixels in this frame (mono8, 255 = the RoI) when the relocator knows them;
# an image of size 0 x 0 when it does not. Keypoints are seeded on these pixels.
sensor_msgs/Image[] masks
