"""ament_python package set-up (also a plain pip-installable Python package)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "marsupial_deploy_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
        ("share/" + package_name + "/config/scenarios", sorted(glob("config/scenarios/*.yaml"))),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
        ("share/" + package_name + "/data", sorted(glob(package_name + "/data/*.mcap"))),
        ("share/" + package_name + "/rosdep", ["rosdep/marsupial_deploy.yaml"]),
    ],
    package_data={package_name: ["data/*", "data/**/*", "msg/*.msg"]},
    include_package_data=True,
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "rosbags", "mcap", "matplotlib", "tqdm"],
    zip_safe=True,
    maintainer="marsupial_deploy_ros maintainers",
    maintainer_email="maintainers@marsupial-deploy.org",
    description="Online deployment planning (SSAP, MCTS-SSAP, closed-loop) for marsupial robot teams.",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "marsupial-deploy = marsupial_deploy_ros.cli:main",
            "deploy_planner = marsupial_deploy_ros.nodes.console:deploy_planner",
            "decision_point_replay = marsupial_deploy_ros.nodes.console:decision_point_replay",
            "carrier_simulator = marsupial_deploy_ros.nodes.console:carrier_simulator",
            "frontier_value_source = marsupial_deploy_ros.nodes.console:frontier_value_source",
            "passenger_release = marsupial_deploy_ros.nodes.console:passenger_release",
            "carrier_planner = marsupial_deploy_ros.nodes.console:carrier_planner",
            "fleet_relay = marsupial_deploy_ros.nodes.console:fleet_relay",
        ],
    },
)
