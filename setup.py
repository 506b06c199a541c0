"""The ament_python package `mav_explore`: the mapper and RL cores and their ROS nodes."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mav_explore"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["mav_explore_ros*", "mav_explore_mapper*", "mav_explore_bag*", "mav_explore_planning*",
                                    "mav_explore_rl*", "mav_explore_missions*", "mav_explore_cli*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.xml")),
    ],
    package_data={"mav_explore_rl": ["models/*.pt", "models/*.json"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="mav_explore maintainers",
    maintainer_email="maintainers@mav-explore.dev",
    description="2D MAV exploration with deep reinforcement learning on ROS 2 Jazzy",
    license="MIT",
    entry_points={
        "console_scripts": [
            "mapper_node = mav_explore_mapper.mapper_node:main",
            "sim_robot_node = mav_explore_mapper.sim_robot_node:main",
            "env_node = mav_explore_rl.env_node:main",
            "trainer_node = mav_explore_rl.trainer_node:main",
            "policy_server_node = mav_explore_rl.policy_server_node:main",
            "explore_node = mav_explore_missions.explore_node:main",
            "recorder_node = mav_explore_bag.recorder_node:main",
            "replay_node = mav_explore_bag.replay_node:main",
            "viewer_node = mav_explore_bag.viewer_node:main",
            "mav-explore = mav_explore_cli.main:main",
        ],
    },
)
