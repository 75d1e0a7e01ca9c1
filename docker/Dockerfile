# flexarm on a full ROS 2 Jazzy install (ros2 CLI, launch, rosbag2).
#   docker build -f docker/Dockerfile -t flexarm .
#   docker run --rm flexarm /ws/docker/smoke.sh      # the image's smoke test (docs/rig.md)
#   docker run --rm -it --network host flexarm ros2 launch flexarm_bringup sim_full.launch.py
# On the rig add: --device /dev/... or --privileged for SocketCAN can0 (docs/rig.md).
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    FLEXARM_ROOT=/ws

# ROS from apt (the image's python3, 3.12 on Ubuntu 24.04): rclpy, messages, launch,
# rosbag2 with mcap, colcon; python3-venv for the venv below.
# Not version-pinned: the ROS apt repository keeps only the current builds.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3-pip \
        python3-venv \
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

# The pip packages go into a venv that also sees apt's (--system-site-packages: rclpy, the
# message packages, launch, colcon, numpy). pip never writes over apt's files: Ubuntu 24.04
# marks its Python "externally managed", and forcing pip past that (the old
# PIP_BREAK_SYSTEM_PACKAGES=1) made the build fail ("Cannot uninstall numpy 1.26.4 ... no
# RECORD file"). numpy stays apt's: ROS's compiled Python modules (rclpy, the message
# type support) are built against it, and a pip numpy 2 in front of them is not
# ABI-compatible. At /ws/.venv, scripts/env.sh (the entrypoint) activates it.
RUN python3 -m venv --system-site-packages /ws/.venv
ENV VIRTUAL_ENV=/ws/.venv \
    PATH=/ws/.venv/bin:$PATH

WORKDIR /ws
COPY requirements.txt /ws/requirements.txt
# torch exactly 2.13.0, CPU build, from the PyTorch CPU index, before anything can pull a CUDA build.
RUN python3 -m pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
# The other pins of requirements.txt; ROS itself and colcon come from apt above (the pip ROS
# wheels are cp311 only), numpy is held at apt's version. scripts/check_image_requirements.py
# resolves this same set for the image's Python against PyPI (tests/test_docker_image.py).
RUN grep -v -E '^(ros-jazzy-|colcon-common-extensions|torch==|numpy==)' requirements.txt > /tmp/requirements-docker.txt \
    && python3 -c 'import numpy; print(f"numpy=={numpy.__version__}")' > /tmp/constraints-apt.txt \
    && python3 -m pip install -r /tmp/requirements-docker.txt -c /tmp/constraints-apt.txt \
    && python3 -c "import numpy, rclpy, torch, sensor_msgs.msg; assert torch.__version__.startswith('2.13.0'), torch.__version__; print('numpy', numpy.__version__, 'torch', torch.__version__)"

COPY config /ws/config
COPY scripts /ws/scripts
COPY ros2_ws/src /ws/ros2_ws/src
WORKDIR /ws/ros2_ws
# colcon run by the venv's python: the console scripts get its shebang, so `ros2 run` and
# `ros2 launch` start the nodes with the venv's packages (scipy, onnxruntime, ...).
RUN . /opt/ros/jazzy/setup.bash \
    && python3 -m colcon build --event-handlers console_cohesion+ \
    && rm -rf build log
WORKDIR /ws

COPY docker/entrypoint.sh /entrypoint.sh
COPY docker/smoke.sh /ws/docker/smoke.sh
RUN chmod +x /entrypoint.sh /ws/docker/smoke.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
