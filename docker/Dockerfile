# flexarm on a full ROS 2 Jazzy install (ros2 CLI, launch, rosbag2).
#   docker build -f docker/Dockerfile -t flexarm .
#   docker run --rm -it --network host flexarm ros2 launch flexarm_bringup sim_full.launch.py
# On the rig add: --device /dev/... or --privileged for SocketCAN can0 (docs/rig.md).
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_BREAK_SYSTEM_PACKAGES=1 \
    FLEXARM_ROOT=/ws

# ROS from apt (python3 of the image): rclpy, messages, launch, rosbag2 with mcap.
# Not version-pinned: the ROS apt repository keeps only the current builds.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3-pip \
        python3-colcon-common-extensions \
        ros-jazzy-ros2launch \
        ros-jazzy-launch-ros \
        ros-jazzy-rosbag2 \
        ros-jazzy-rosbag2-storage-mcap \
        ros-jazzy-diagnostic-msgs \
        ros-jazzy-trajectory-msgs \
        can-utils \
        iproute2 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
COPY requirements.txt /ws/requirements.txt
# torch exactly 2.13.0, CPU build, from the PyTorch CPU index, before anything can pull a CUDA build.
RUN python3 -m pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
# The other pins of requirements.txt; ROS itself and colcon come from apt above,
# so the pip ROS wheels (cp311 only) are left out.
RUN grep -v -E '^(ros-jazzy-|colcon-common-extensions|torch==)' requirements.txt > /tmp/requirements-docker.txt \
    && python3 -m pip install -r /tmp/requirements-docker.txt \
    && python3 -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"

COPY config /ws/config
COPY scripts /ws/scripts
COPY ros2_ws/src /ws/ros2_ws/src
WORKDIR /ws/ros2_ws
RUN . /opt/ros/jazzy/setup.bash \
    && colcon build --event-handlers console_cohesion+ \
    && rm -rf build log
WORKDIR /ws

COPY docker/entrypoint.sh /entrypoint.sh
RUN chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
