"""ament_python setup of the cirl_rl_robot ROS 2 package (colcon build --packages-select cirl_rl_robot)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "cirl_rl_robot"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/launch", glob("launch/*.launch.py")),
        (f"share/{package_name}/config", glob("config/*.yaml") + glob("config/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="cirl-rl maintainers",
    maintainer_email="cirl-rl@example.org",
    description="ROS 2 Jazzy overlay of cirl-rl for Jetbot rollouts",
    license="MIT",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "rollout = cirl_rl_robot.node:main",
            "harvest = cirl_rl_robot.harvest:main",
            "dds_bridge = cirl_rl_robot.dds:main",
            "watchdog = cirl_rl_robot.watchdog_node:main",
            "lab_graph = cirl_rl_robot.lab_graph:main",
        ],
    },
)
