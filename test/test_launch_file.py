"""launch/quad_stability.launch.py, for `ros2 launch` on a full ROS 2 install.

ROS launch is not installable here, so the file runs against small stand-ins for
the few launch / launch_ros names it uses, which only record what they were given;
what it names is checked against setup.py's EXECUTABLES, the launcher's node list
and config/.
"""
import sys
import types
from pathlib import Path

import pytest

from quad_stability_sim.launcher import NODE_MODULES
from test_launcher import setup_py_executables

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "quad_stability.launch.py"
ARGUMENTS = {"params_file", "gait", "namespace", "use_sim_time"}


class Recorded:
    """Stands in for a launch action or substitution: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Recorded):
    def perform(self, context):
        return context[self.args[0]]


@pytest.fixture
def launch_module(monkeypatch):
    stand_ins = {
        "launch": {"LaunchDescription": Recorded},
        "launch.actions": {"DeclareLaunchArgument": Recorded, "OpaqueFunction": Recorded},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration, "PathJoinSubstitution": Recorded},
        "launch_ros": {},
        "launch_ros.actions": {"Node": Recorded},
        "launch_ros.substitutions": {"FindPackageShare": Recorded},
    }
    for name, attrs in stand_ins.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    module = types.ModuleType("quad_stability_launch")
    exec(compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec"), module.__dict__)
    return module


def described(module):
    """(declared arguments by name, the OpaqueFunction's function)."""
    actions = module.generate_launch_description().args[0]
    declared = {a.args[0]: a for a in actions if a.args and isinstance(a.args[0], str)}
    (opaque,) = [a for a in actions if "function" in a.kwargs]
    return declared, opaque.kwargs["function"]


def started(module, **values):
    context = {"namespace": "", "params_file": "/p.yaml", "gait": "", "use_sim_time": "true", **values}
    return {n.kwargs["name"]: n.kwargs for n in described(module)[1](context)}


def test_the_launch_arguments_and_the_default_params_file(launch_module):
    declared, _ = described(launch_module)
    assert set(declared) == ARGUMENTS
    default = declared["params_file"].kwargs["default_value"]  # PathJoinSubstitution([share, "config", file])
    share, *parts = default.args[0]
    assert share.args == ("quad_stability",)
    assert (REPO.joinpath(*parts)).is_file(), parts


def test_every_node_is_an_executable_of_setup_py_under_its_own_name(launch_module):
    nodes = started(launch_module)
    executables = setup_py_executables()
    assert set(nodes) == set(NODE_MODULES)  # the launcher's one list of nodes
    for name, kw in nodes.items():
        assert kw["package"] == "quad_stability" and kw["executable"] == name and name in executables
        assert kw["parameters"][0] == "/p.yaml"


def test_namespace_gait_and_sim_time(launch_module):
    nodes = started(launch_module, namespace="/robot1", gait="trot")
    for name, kw in nodes.items():
        assert kw["namespace"] == "robot1" and kw["remappings"] == [("/clock", "/robot1/clock")], name
        assert kw["parameters"][1]["use_sim_time"] is (name != "pybullet_sim"), name
    assert nodes["gait_scheduler"]["parameters"][1]["gait"] == "trot"
    assert all("gait" not in kw["parameters"][1] for name, kw in nodes.items() if name != "gait_scheduler")
    root = started(launch_module, use_sim_time="false")
    assert all(kw["namespace"] == "" and kw["remappings"] == [] for kw in root.values())
    assert "gait" not in root["gait_scheduler"]["parameters"][1]
    assert root["grf_controller"]["parameters"][1]["use_sim_time"] is False


def test_setup_py_installs_the_launch_file():
    text = (REPO / "setup.py").read_text()
    assert 'f"share/{PACKAGE}/launch"' in text and "launch/*.launch.py" in text
