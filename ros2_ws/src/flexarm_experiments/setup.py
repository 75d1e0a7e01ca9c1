from setuptools import find_packages, setup

package_name = "flexarm_experiments"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm developers",
    maintainer_email="dev@flexarm.local",
    description="The deployed loop in one process, planner x controller evaluation, the paper reproduced.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "flexarm_evaluate = flexarm_experiments.evaluate:main",
        ],
    },
)
