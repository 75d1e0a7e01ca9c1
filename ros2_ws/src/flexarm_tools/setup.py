import os
from glob import glob

from setuptools import find_packages, setup

package_name = "flexarm_tools"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "config", "foxglove"), glob("config/foxglove/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm developers",
    maintainer_email="dev@flexarm.local",
    description="The flexarm command: launch, demo, record/replay, analyze/report, graph tools, live view.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "flexarm = flexarm_tools.cli:main",
        ],
    },
)
