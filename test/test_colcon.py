"""A user's full install: `colcon build` of this checkout and its interface package in a
workspace, then the executables the way `ros2 run` finds them.

The workspace is a temporary one with a copy of the checkout in src/. colcon does not
descend into a package, so quad_stability_msgs/ (inside the checkout) is named as a
base path of its own, as docs/running.md says. The venv is the underlay: its PyPI ROS
wheels, ament_cmake and the rosidl generators (requirements-interfaces.txt), with the
cmake flags that the pip-only venv needs (scripts/bootstrap.sh build_interfaces).
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import domains
from test_launcher import setup_py_executables

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "quad_stability"
VENV_BIN = os.path.dirname(sys.executable)
COLCON = shutil.which("colcon", path=VENV_BIN)
BUILD_TIMEOUT_S = 300


def domain() -> str:
    return str(domains.domain("colcon"))


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    if COLCON is None:
        pytest.fail(f"colcon is not installed in {VENV_BIN} (requirements.txt)")
    ws = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(REPO, ws / "src" / PACKAGE, ignore=shutil.ignore_patterns(
        ".git", "build", "install", "log", "out", ".venv", "__pycache__", "*.egg-info", ".pytest_cache"))
    env = dict(os.environ, PATH=VENV_BIN + os.pathsep + os.environ.get("PATH", ""),
               AMENT_PREFIX_PATH=sys.prefix, CMAKE_PREFIX_PATH=sys.prefix)
    argv = [COLCON, "build", "--base-paths", f"src/{PACKAGE}", f"src/{PACKAGE}/quad_stability_msgs",
            "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF",
            "-DQUAD_STABILITY_FIX_WHEEL_PYTHON_INCLUDES=ON"]
    result = subprocess.run(argv, cwd=ws, env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    for package in ("quad_stability_msgs", PACKAGE):  # the interface package first: quad_stability depends on it
        assert f"Finished <<< {package} " in result.stdout, result.stdout[-4000:]
    assert result.stdout.index("Finished <<< quad_stability_msgs") < result.stdout.index(f"Starting >>> {PACKAGE}\n")
    return ws


def sourced_env(ws: Path) -> dict:
    """The environment after `. install/setup.sh` (what a user does before ros2 run)."""
    out = subprocess.run(["sh", "-c", ". ./install/setup.sh && env -0"], cwd=ws, capture_output=True, check=True,
                         env=dict(os.environ, PATH=VENV_BIN + os.pathsep + os.environ.get("PATH", ""),
                                  AMENT_PREFIX_PATH=sys.prefix)).stdout
    env = dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=domain())
    return env


def test_the_install_prefix_holds_what_ros2_run_and_ros2_launch_need(workspace):
    prefix = workspace / "install" / PACKAGE
    for exe in setup_py_executables():
        path = prefix / "lib" / PACKAGE / exe
        assert path.is_file() and os.access(path, os.X_OK), path
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    assert (prefix / "share" / PACKAGE / "package.xml").is_file()
    for folder, pattern in (("config", "*.yaml"), ("urdf", "*.urdf"), ("launch", "*.launch.py")):
        shipped = sorted(p.name for p in (REPO / folder).glob(pattern))
        assert shipped and sorted(p.name for p in (prefix / "share" / PACKAGE / folder).iterdir()) == shipped, folder
    msgs = workspace / "install" / "quad_stability_msgs"
    assert (msgs / "share" / "ament_index" / "resource_index" / "packages" / "quad_stability_msgs").is_file()


def test_ros2_run_finds_and_runs_the_installed_executable(workspace):
    env = sourced_env(workspace)
    install = str(workspace / "install")
    # ros2 run's look-up: get_package_prefix(pkg) + /lib/<pkg>/<exe>; and what the code imports
    probe = ("import os, quad_stability, quad_stability_msgs.msg\n"
             "from ament_index_python.packages import get_package_prefix\n"
             "from quad_stability.paths import default_urdf_path, share_path\n"
             f"print(os.path.join(get_package_prefix({PACKAGE!r}), 'lib', {PACKAGE!r}, 'gait_scheduler'))\n"
             "print(quad_stability.__file__); print(quad_stability_msgs.msg.__file__)\n"
             "print(default_urdf_path()); print(share_path('config', 'tuned.yaml'))\n")
    result = subprocess.run([sys.executable, "-c", probe], env=env, cwd=workspace, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    exe, *used = result.stdout.split()
    for path in [exe] + used:  # the workspace's, not the checkout's or the venv's copy
        assert path.startswith(install), (path, result.stdout)
    run = subprocess.run([exe, "--ros-args", "-p", "walk_duty:=2.0"], env=env, cwd=workspace,
                         capture_output=True, text=True, timeout=120)
    output = run.stdout + run.stderr
    assert run.returncode == 2, output
    assert "walk_duty" in output and "0.5" in output and "0.95" in output, output
