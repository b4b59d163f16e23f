"""ament_python package: colcon builds it on a ROS install, pip installs it into a venv.

pip ignores setup.cfg's install_scripts (console scripts land in bin/), so each
executable is also written as a small wrapper into lib/quad_stability/, where
`ros2 run quad_stability <exe>` looks (get_package_prefix() + '/lib/' + pkg).
"""
import glob
import os

from setuptools import find_packages, setup

PACKAGE = "quad_stability"

# exe name -> "module:function"; the one list of executables.
EXECUTABLES = {
    "gait_scheduler": "quad_stability.nodes.gait_scheduler:main",
    "state_estimator": "quad_stability.nodes.state_estimator:main",
    "com_planner": "quad_stability.nodes.com_planner:main",
    "grf_controller": "quad_stability.nodes.grf_controller:main",
    "state_publisher": "quad_stability.nodes.state_publisher:main",
    "pybullet_sim": "quad_stability_sim.sim_node:main",
    "quad-stability-launch": "quad_stability_sim.launcher:main",
    "quad-stability-cmd-vel": "quad_stability_sim.cmd_vel:main",
    "quad-stability-demo": "quad_stability_sim.demo:main",
    "quad-stability-bag": "quad_stability_sim.bag.cli:main",
    "quad-stability-report": "quad_stability_sim.report:main",
    "quad-stability-experiment": "quad_stability_sim.experiment:main",
    "quad-stability-param": "quad_stability_sim.param_cli:main",
    "quad-stability-foxglove": "quad_stability_sim.foxglove_bridge:main",
}

WRAPPER_DIR = os.path.join("build", "ros2_run_wrappers")


def write_wrappers():
    os.makedirs(WRAPPER_DIR, exist_ok=True)
    paths = []
    for exe, target in EXECUTABLES.items():
        module, func = target.split(":")
        path = os.path.join(WRAPPER_DIR, exe)
        with open(path, "w") as f:
            f.write(f"#!/usr/bin/env python3\nimport sys\nfrom {module} import {func}\nsys.exit({func}())\n")
        os.chmod(path, 0o755)
        paths.append(path)
    return paths


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["quad_stability", "quad_stability.*", "quad_stability_sim", "quad_stability_sim.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob.glob("config/*.yaml"))),
        (f"share/{PACKAGE}/urdf", sorted(glob.glob("urdf/*.urdf"))),
        (f"share/{PACKAGE}/launch", sorted(glob.glob("launch/*.launch.py"))),  # ros2 launch quad_stability ...
        (f"lib/{PACKAGE}", write_wrappers()),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="quad_stability developers",
    description="Quadruped locomotion with CoM dynamic planning (Han et al. 2023) for ROS 2 Jazzy",
    license="BSD-3-Clause",
    entry_points={"console_scripts": [f"{exe} = {target}" for exe, target in EXECUTABLES.items()]},
)
