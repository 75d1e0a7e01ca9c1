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
        (os.path.join("share", package_name, "launch"), glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm developers",
    maintainer_email="dev@flexarm.local",
    description="Launch tooling: graphs, launch files, the launcher, lifecycle client, effective configuration.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
)
