import os
from glob import glob

from setuptools import find_packages, setup

package_name = "flexarm_planner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "config"), glob("config/*.yaml")),
        (os.path.join("share", package_name, "launch"), glob("launch/*.launch.py")),
        (os.path.join("share", package_name, "policies"), glob("policies/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm developers",
    maintainer_email="dev@flexarm.local",
    description=(
        "10 Hz SAC motion planner (ONNX/torch), CPT and input-shaping baselines, training environment and training."
    ),
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "sac_planner = flexarm_planner.planner_node:main",
            "flexarm_train = flexarm_planner.train:main",
        ],
    },
)
