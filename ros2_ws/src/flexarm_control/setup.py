import os
from glob import glob

from setuptools import find_packages, setup

package_name = "flexarm_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "config"), glob("config/*.yaml")),
        (os.path.join("share", package_name, "launch"), glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm developers",
    maintainer_email="dev@flexarm.local",
    description="1 kHz nonlinear PDE controller, PID baseline, state estimation and actuation (force loop).",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "pde_controller = flexarm_control.controller_node:main_pde",
            "pid_controller = flexarm_control.controller_node:main_pid",
            "rig_controller = flexarm_control.rig_node:main",
            "rig_pid_controller = flexarm_control.rig_node:main_pid",
        ],
    },
)
