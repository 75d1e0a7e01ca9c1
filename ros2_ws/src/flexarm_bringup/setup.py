import os
from glob import glob

from setuptools import find_packages, setup

package_name = "flexarm_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "config"), glob("config/*.yaml")),
        (os.path.join("share", package_name, "config", "graphs"), glob("config/graphs/*.yaml")),
        (os.path.join("share", package_name, "config", "foxglove"), glob("config/foxglove/*.json")),
        (os.path.join("share", package_name, "launch"), glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm developers",
    maintainer_email="dev@flexarm.local",
    description="Launch files, graph configs, the flexarm command (launcher, recorder, replay, analysis).",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "flexarm = flexarm_bringup.cli:main",
            "recorder = flexarm_bringup.recorder_node:main",
            "replay = flexarm_bringup.replay_node:main",
        ],
    },
)
