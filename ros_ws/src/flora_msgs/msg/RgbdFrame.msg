# One synchronised RGB-D frame: colour, depth aligned to it, and the colour camera's intrinsics.
# header.stamp is the camera frame's stamp (colour and depth share it).
std_msgs/Header header
sensor_msgs/Image color
sensor_msgs/Image depth
sensor_msgs/CameraInfo camera_info
