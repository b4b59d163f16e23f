"""The ceiling: the real nodes with no computation.

Each pass-through node is the real node class, constructed as usual, with only
its core computation replaced by a constant answer: the core object's method
answers its first real result again at every later call (the simulator's
physics step does nothing). The message flow, the stamp sync, the conversions
and the publishing are the node's own, so whatever the nodes send and wait for,
the pass-through stack sends and waits for the same. What it measures: how fast
the same processes and topics can go when the nodes compute nothing, the
ceiling of the real stack's real-time factor on this machine.

    python benchmarks/passthrough.py [quad-stability-launch arguments]   # one process per node
    python -c "from passthrough import main_grf_controller; main_grf_controller()" --ros-args ...

The first runs the launcher with its NODE_MODULES pointed at the main_<node>
functions below (the launcher itself is unchanged). `apply(name, node)` does the
replacement on a live node, e.g. one of an InProcessStack (stack_worker.py
ceiling). A core attribute the node no longer has is an error, not a silent
no-op: then CORES below needs the new name.
"""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
if os.path.dirname(HERE) not in sys.path:
    sys.path.insert(0, os.path.dirname(HERE))  # the checkout's packages, as the other scripts

# node name -> the core computations replaced: (attribute path on the node, "cached" | "noop")
CORES = {
    "pybullet_sim": (("backend.step", "noop"), ("backend.read_sensors", "cached"),
                     ("backend.base_truth", "cached"), ("backend.fell", "cached")),
    "gait_scheduler": (("scheduler.update", "cached"),),
    "state_estimator": (("odometry.update", "cached"),),
    "com_planner": (("planner.update", "cached"),),
    "grf_controller": (("controller.compute", "cached"),),
    "state_publisher": (("robot.joint_transforms", "cached"),),
}


class Replaced:
    """A core method replaced on its instance: the first call's result again ("cached"), or None ("noop")."""

    def __init__(self, label: str, function, how: str):
        if how not in ("cached", "noop"):
            raise ValueError(f"{label}: unknown replacement {how!r}")
        self.label, self.function, self.how = label, function, how
        self.calls = 0
        self.answer = None
        self.has_answer = False

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.how == "noop":
            return None
        if not self.has_answer:
            self.answer = self.function(*args, **kwargs)
            self.has_answer = True
        return self.answer


def _owner(node, path: str):
    owner = node
    *parents, name = path.split(".")
    for part in parents:
        owner = getattr(owner, part, None)
    if not callable(getattr(owner, name, None)):
        raise AttributeError(f"{type(node).__name__}: no method {path} to replace (passthrough.CORES is out of date)")
    return owner, name


def apply(name: str, node) -> dict:
    """Replaces node's core computations (CORES[name]) on their instances; returns {path: Replaced}."""
    replaced = {}
    for path, how in CORES[name]:
        owner, attribute = _owner(node, path)
        # an instance attribute shadows the method: the node calls self.<core>.<method>(...)
        stub = Replaced(f"{name} {path}", getattr(owner, attribute), how)
        setattr(owner, attribute, stub)
        replaced[path] = stub
    node.passthrough = replaced
    return replaced


def node_classes() -> dict:
    from quad_stability_sim.stack import NODE_CLASSES  # the project's one list of node classes
    return NODE_CLASSES


def make_node(name: str, **kwargs):
    """The real node `name`, constructed with kwargs, its core replaced."""
    node = node_classes()[name](**kwargs)
    apply(name, node)
    return node


def run_node(name: str, args=None) -> int:
    """A node process's main: the node's own main loop (common.run) around the pass-through node."""
    from quad_stability.nodes import common
    return common.run(lambda: make_node(name), args)


def main_pybullet_sim(args=None):
    return run_node("pybullet_sim", args)


def main_gait_scheduler(args=None):
    return run_node("gait_scheduler", args)


def main_state_estimator(args=None):
    return run_node("state_estimator", args)


def main_com_planner(args=None):
    return run_node("com_planner", args)


def main_grf_controller(args=None):
    return run_node("grf_controller", args)


def main_state_publisher(args=None):
    return run_node("state_publisher", args)


def launcher_modules() -> dict:
    """The launcher's NODE_MODULES for the pass-through stack (children import this file by name)."""
    return {name: f"passthrough:main_{name}" for name in CORES}


def main(argv=None) -> int:
    """quad-stability-launch with every node a pass-through node (same arguments)."""
    from quad_stability_sim import launcher

    missing = set(launcher.NODE_MODULES) - set(CORES)
    if missing:
        raise SystemExit(f"passthrough: no pass-through for {sorted(missing)}: add them to CORES")
    launcher.NODE_MODULES.update(launcher_modules())
    # the children run with the launcher's environment: let them find this module
    os.environ["PYTHONPATH"] = os.pathsep.join([HERE] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    return launcher.main(argv)


if __name__ == "__main__":
    sys.exit(main())
