"""ament_python / setuptools build of bladevib_ros.

Builds with ``colcon build`` on a Jazzy install and with ``pip install -e .``
in the project's venv (scripts/env.sh).
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "bladevib_ros"
NODES = [
    "bag_player",
    "bag_recorder",
    "undistort",
    "tracker",
    "mavlink_bridge",
    "drift_compensator",
    "modal_identifier",
    "overlay",
    "console",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["web/*.html"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenes", glob("config/scenes/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="bladevib_ros developers",
    description="Vision-based vibration measurement of wind-turbine blades from a UAV.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": ["bladevib = bladevib_ros.cli:main"]
        + [f"{n} = bladevib_ros.nodes.{n}:main" for n in NODES],
    },
)
