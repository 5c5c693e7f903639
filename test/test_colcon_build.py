"""The package builds with colcon as on a companion computer with Jazzy, and runs from the install space.

colcon and Jazzy's ament_package come from PyPI into a throw-away venv (platform-facts);
the built entry points are then run with this project's interpreter, which has rclpy.
Slow (about a minute, needs PyPI): ``scripts/test.sh -m slow test/test_colcon_build.py``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from session_bags import read_messages, write_session

from bladevib_ros.io.bag import IMAGE_TOPIC

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ["package.xml", "setup.py", "setup.cfg", "resource", "bladevib_ros", "config"]
COLCON = ["colcon-common-extensions", "ros-ament-package==0.16.4"]  # 0.16.x is Jazzy's ament_package

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("colcon")
    venv.create(tmp / "venv", with_pip=True)
    pip = subprocess.run([str(tmp / "venv/bin/pip"), "install", "-q", *COLCON], capture_output=True, text=True)
    if pip.returncode != 0:
        pytest.skip(f"cannot install colcon from PyPI: {pip.stderr.strip().splitlines()[-1:]}")
    src = tmp / "src" / "bladevib_ros"  # outside the project, so colcon does not scan .venv
    src.mkdir(parents=True)
    for name in SOURCES:
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy)(ROOT / name, src / name)
    ws = tmp / "ws"
    ws.mkdir()
    env = {**os.environ, "PATH": f"{tmp / 'venv/bin'}{os.pathsep}{os.environ['PATH']}"}
    build = subprocess.run(["colcon", "build", "--base-paths", str(tmp / "src")], cwd=ws, env=env,
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout + build.stderr
    return ws / "install"


def _run_installed(install: Path, script: str, *args: str) -> subprocess.CompletedProcess:
    """``install/<pkg>/lib/<pkg>/<script>`` after sourcing install/setup.bash, with an interpreter that has rclpy."""
    exe = install / "bladevib_ros" / "lib" / "bladevib_ros" / script
    command = f". {install}/setup.bash && exec {sys.executable} {exe} " + " ".join(f"'{a}'" for a in args)
    return subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120)


def test_install_space_has_the_executables_and_data(install):
    lib = install / "bladevib_ros" / "lib" / "bladevib_ros"
    nodes = {"bag_player", "bag_recorder", "undistort", "tracker", "mavlink_bridge", "drift_compensator", "modal_identifier"}
    assert {p.name for p in lib.iterdir()} >= nodes | {"bladevib"}
    share = install / "bladevib_ros" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "bladevib_ros").is_file()
    assert {p.name for p in (share / "bladevib_ros" / "config").iterdir()} >= {"graph.yaml", "fastdds_shm.xml"}


def test_installed_graph_replays_a_bag_with_the_installed_config(install, tmp_path):
    src = write_session(tmp_path / "src", 20, "mcap")
    params = tmp_path / "p.yaml"  # the shipped graph.yaml for the player, a recorder writing to tmp
    params.write_text((install / "bladevib_ros/share/bladevib_ros/config/graph.yaml").read_text()
                      + f"\n/**/bag_recorder:\n  ros__parameters:\n    output: {tmp_path / 'out'}\n"
                        f"    topics: [{IMAGE_TOPIC}]\n")
    proc = _run_installed(install, "bladevib", "graph", "--params", str(params), "--bag", str(src),
                          "--nodes", "bag_player,bag_recorder")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("graph: finished")
    assert read_messages(tmp_path / "out", [IMAGE_TOPIC]) == read_messages(src, [IMAGE_TOPIC])


def test_installed_node_reports_bad_input_in_one_line(install, tmp_path):
    proc = _run_installed(install, "bag_player", "--ros-args", "-p", f"bag:={tmp_path / 'nope'}")
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"bag_player: error: bag directory not found: {tmp_path / 'nope'}"
