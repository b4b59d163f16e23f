"""package.xml against what the code needs: every dependency of requirements.txt is either
declared under its rosdep key or named in docs/running.md as one to pip install, and the
licence is the same in package.xml, setup.py and LICENSE.

The keys were checked against rosdistro (rosdep/base.yaml, rosdep/python.yaml and
jazzy/distribution.yaml) with `rosdep install --simulate` (docs/running.md, "A full ROS 2 install").
"""
import re
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# requirements.txt name -> the rosdep keys that bring it on a Jazzy install (run or test)
ROSDEP_KEYS = {
    "ros-jazzy-rclpy": ["rclpy", "rcl_interfaces", "builtin_interfaces", "rosgraph_msgs", "ament_index_python"],
    "ros-jazzy-common-interfaces": ["std_msgs", "geometry_msgs", "sensor_msgs", "nav_msgs", "trajectory_msgs",
                                    "visualization_msgs", "diagnostic_msgs"],
    "ros-jazzy-std-srvs": ["std_srvs"],
    "numpy": ["python3-numpy"],
    "PyYAML": ["python3-yaml"],
    "pin": ["pinocchio"],
    "proxsuite": ["proxsuite"],
    "pybullet": ["python3-pybullet-pip"],
    "mcap-ros2-support": ["mcap-ros2-support"],
    "rosbags": ["python3-rosbags-pip"],
    "quadprog": ["quadprog-pip"],
    "matplotlib": ["python3-matplotlib", "python3-pil"],
    "pytest": ["python3-pytest"],
    "hypothesis": ["python3-hypothesis"],
    "scipy": ["python3-scipy"],
}
PIP_ONLY = ["mcap", "osqp", "foxglove-sdk", "websockets", "ray"]  # no rosdep key: docs/running.md says how to install them
NOT_DEPENDENCIES = {"setuptools", "wheel"}  # the venv's build tools
TOOLS = re.compile(r"^(colcon-|distlib$|coverage$|pytest-)")  # colcon and what it pulls in: not the package's


def requirements() -> dict:
    pins = {}
    for line in (REPO / "requirements.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[re.sub(r"\[.*\]", "", name)] = version
    return pins


def package_xml():
    return ET.parse(REPO / "package.xml").getroot()


def test_every_requirement_is_declared_or_named_in_the_install_docs():
    declared = {e.text for tag in ("exec_depend", "test_depend", "depend") for e in package_xml().iter(tag)}
    readme = (REPO / "docs" / "running.md").read_text().split("## A full ROS 2 install", 1)[1].split("\n## ", 1)[0]
    for name, version in requirements().items():
        if name in NOT_DEPENDENCIES or TOOLS.match(name):
            continue
        if name in PIP_ONLY:
            assert f"{name}=={version}" in readme, f"docs/running.md: how to install {name}=={version}"
            continue
        assert name in ROSDEP_KEYS, f"{name}: add its rosdep key to package.xml and to ROSDEP_KEYS here"
        missing = [key for key in ROSDEP_KEYS[name] if key not in declared]
        assert not missing, f"package.xml lacks {missing} (for {name})"
    assert "quad_stability_msgs" in declared and {"launch", "launch_ros", "ros2launch"} <= declared


def test_the_licence_is_bsd_3_clause_everywhere():
    assert package_xml().find("license").text == "BSD-3-Clause"
    assert 'license="BSD-3-Clause"' in (REPO / "setup.py").read_text()
    text = (REPO / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License") and "Copyright (c) 2026, quad_stability developers" in text
    assert ET.parse(REPO / "quad_stability_msgs" / "package.xml").getroot().find("license").text == "BSD-3-Clause"
