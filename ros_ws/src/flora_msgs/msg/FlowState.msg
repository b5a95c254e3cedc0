# The motion flow o_t: tracked keypoints of every RoI in the canonical object-centric frame.
# header.stamp is the stamp of the source camera frame.
std_msgs/Header header
uint32 episode
uint32 step
# Name of the canonical frame the points are expressed in (see flora/flow docs).
string canonical_frame_id
# RoI names and the number of points of each, in order; points are grouped by RoI.
string[] names
uint32[] counts
# Points as a flat array, three values per point (x, y, z), metres, sum(counts) points.
float32[] points
# 1 where the point was tracked in this frame, 0 where it is occluded or lost.
uint8[] visible
# Per RoI, three values (x, y, z), metres: the middle of its t = 0 extent carried by its points' motion
# (flora/flow/carried_centre.py); NaN for an RoI without one; empty when the flow carries none.
float32[] centres
