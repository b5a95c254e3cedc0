# Robot-PC image: system ROS 2 Jazzy (Ubuntu 24.04, Python 3.12) + FLORA-ROS built with colcon.
# Not built in this project's CI (no Docker engine runs there); it takes the same steps as
# `make setup`, except that rclpy and the message generators come from the system ROS.
#   docker build -f docker/Dockerfile.robot -t flora-ros:robot .
#   docker run --rm -it --network host --ipc host flora-ros:robot
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        python3-venv python3-pip python3-colcon-common-extensions \
        ros-jazzy-rmw-fastrtps-cpp libegl1 libegl-mesa0 libgl1-mesa-dri \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/flora_ros
COPY . .

# Python dependencies in a venv that also sees the system ROS packages (rclpy, generated messages).
# Unverified here: Ubuntu's ROS message extensions are built against Ubuntu's numpy 1.x; if the
# pinned numpy 2 breaks them, install with numpy<2 (issue: robot PC).
RUN python3 -m venv --system-site-packages /opt/flora_venv \
    && /opt/flora_venv/bin/pip install --no-cache-dir -c requirements/constraints.txt -e ".[dev]"

# flora_msgs and the flora_ros ament_python package, against the system ROS.
RUN source /opt/ros/jazzy/setup.bash \
    && cd ros_ws \
    && colcon build --symlink-install --cmake-args -DBUILD_TESTING=OFF

ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    MUJOCO_GL=egl \
    PATH=/opt/flora_venv/bin:$PATH
RUN echo 'source /opt/ros/jazzy/setup.bash && source /opt/flora_ros/ros_ws/install/setup.bash' >> /root/.bashrc
CMD ["bash"]
