"""The whole stack in one process on one executor: the simulator, the four
controller nodes, the state publisher (tf) and the monitor, each its own rclpy node. The path the tests
and `quad-stability-launch --in-process` use.

Signals: while the stack spins (spin_until, run) and while it closes, SIGINT and
SIGTERM are deferred (nodes/stopping.deferred): the spin stops between callbacks,
then the signal goes to the handler the caller had (KeyboardInterrupt by default,
the launcher's flag under the launcher). A callback is never cut in half, so
there is no "[FATAL] Exception in ... callback" and a recording bag is closed
complete.
"""
import time

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter

from quad_stability.nodes.com_planner import ComPlannerNode
from quad_stability.nodes.gait_scheduler import GaitSchedulerNode
from quad_stability.nodes.grf_controller import GrfControllerNode
from quad_stability.nodes.state_estimator import StateEstimatorNode
from quad_stability.nodes.state_publisher import StatePublisherNode
from quad_stability.nodes import namespace as ros_namespace, stopping
from quad_stability.paths import share_path
from quad_stability_sim.launcher import NEWEST_INPUTS_NODES
from quad_stability_sim.monitor import Monitor
from quad_stability_sim.sim_node import PybulletSimNode

NODE_CLASSES = {"pybullet_sim": PybulletSimNode, "gait_scheduler": GaitSchedulerNode,
                "state_estimator": StateEstimatorNode, "com_planner": ComPlannerNode,
                "grf_controller": GrfControllerNode, "state_publisher": StatePublisherNode}


RECORDER_MATCH_TIMEOUT_S = 10.0


def default_params_file() -> str:
    return share_path("config", "tuned.yaml")


class InProcessStack:
    """Build with a params file and per-node overrides ({node: {name: value}}); `run()`.

    executor: "events" (rclpy's EventsExecutor, about twice as fast here) or "single"
    (SingleThreadedExecutor). Either way one executor runs every node in this thread.
    record_dir: record every topic into this bag directory (a BagRecorderNode on the
    same executor, created first and matched with every publisher before the first spin, so
    the bag holds every tick; closed with the stack).
    namespace: every node (the monitor and the recorder too) in this namespace, on its own
    <namespace>/clock (nodes/namespace.py), so that two stacks can share one domain.
    """

    def __init__(self, params_file=None, overrides=None, gait=None, mode="lockstep", schedule=(), nodes=None,
                 executor="events", record_dir=None, namespace="/"):
        self.namespace = ros_namespace.normalize(namespace)  # first: a bad name leaves nothing to close
        ns_args = ros_namespace.ros_arguments(self.namespace)
        self.context = Context()
        self.context.init()
        self.params_file = params_file or default_params_file()
        overrides = {k: dict(v) for k, v in (overrides or {}).items()}
        overrides.setdefault("pybullet_sim", {})["mode"] = mode
        for name in NEWEST_INPUTS_NODES:  # real time: the newest inputs; lockstep: every tick
            overrides.setdefault(name, {}).setdefault("newest_inputs", mode == "realtime")
        if gait:
            overrides.setdefault("gait_scheduler", {})["gait"] = gait
        self.nodes = {}
        self.recorder = None
        self.extra_nodes = []  # nodes a caller added to the executor, destroyed with the stack
        names = list(nodes or NODE_CLASSES)

        def build(name):
            sim_time = name != "pybullet_sim"  # the simulator is the clock
            params = [Parameter("use_sim_time", value=sim_time)]
            params += [Parameter(k, value=v) for k, v in overrides.get(name, {}).items()]
            self.nodes[name] = NODE_CLASSES[name](
                context=self.context, cli_args=["--ros-args", "--params-file", self.params_file] + ns_args,
                parameter_overrides=params)
            return self.nodes[name]

        try:
            if record_dir:  # first: subscribed before anything publishes
                from quad_stability_sim.bag.recorder import BagRecorderNode
                self.recorder = BagRecorderNode(record_dir, context=self.context, cli_args=["--ros-args"] + ns_args,
                                                parameter_overrides=[Parameter("use_sim_time", value=True)])
            for name in names:
                if name != "pybullet_sim":
                    build(name)
            self.monitor = Monitor(schedule, context=self.context, cli_args=["--ros-args"] + ns_args,
                                   parameter_overrides=[Parameter("use_sim_time", value=True)])
        except Exception:
            self.close()
            raise
        self.executor = EventsExecutor(context=self.context) if executor == "events" else SingleThreadedExecutor(context=self.context)
        for node in self._all_nodes():
            self.executor.add_node(node)
        try:
            self._send_first_step()
            if "pybullet_sim" in names:  # last: its first tick comes when the rest has the schedule's first step
                self.executor.add_node(build("pybullet_sim"))
            if self.recorder is not None:
                self.wait_for_recorder()  # the simulator's publishers too: its first tick comes at its first spin
        except Exception:
            self.close()
            raise

    def _send_first_step(self):
        """The schedule's step at t = 0 reaches the gait scheduler and the planner before tick 0
        (Monitor.send_first_step), so a lockstep run does not depend on when it arrives."""
        gait, planner = self.nodes.get("gait_scheduler"), self.nodes.get("com_planner")
        if gait is None or planner is None or self.monitor.step_at(0.0) is None:
            return
        spin = lambda: self.executor.spin_once(timeout_sec=0.01)  # noqa: E731
        if not (self.monitor.send_first_step(spin) and self.spin_until(
                lambda: gait.last_cmd_ns is not None and planner.command.t_last_command is not None, 10.0)):
            raise RuntimeError("the gait scheduler or the planner did not get the schedule's first step")

    def wait_for_recorder(self, wall_timeout_s: float = RECORDER_MATCH_TIMEOUT_S) -> None:
        """Before the first spin (nothing has stepped): until the recorder's subscriptions have
        matched every publisher of the stack, so that the bag holds every tick from the first.
        Matching is DDS's work in its own threads; nothing needs to spin meanwhile."""
        deadline = time.monotonic() + wall_timeout_s
        while (unmatched := self.recorder.unmatched()) and time.monotonic() < deadline:
            time.sleep(0.01)
        if unmatched:
            raise RuntimeError(f"the bag recorder did not match the publishers of {', '.join(unmatched)} "
                               f"within {wall_timeout_s:g} s")

    def _all_nodes(self):
        extra = [getattr(self, "monitor", None), getattr(self, "recorder", None)] + self.extra_nodes
        return list(self.nodes.values()) + [n for n in extra if n is not None]

    def spin_until(self, condition, wall_timeout_s: float) -> bool:
        """Spins until condition() or the wall-clock deadline; True if the condition held.
        A stop signal ends the spin between two callbacks and is then handed on."""
        deadline = time.monotonic() + wall_timeout_s
        with stopping.deferred() as stop:
            while time.monotonic() < deadline and not stop:
                if condition():
                    return True
                self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def run(self, duration_s: float, wall_timeout_s: float | None = None, stop_on_fall=True) -> dict:
        """Runs to `duration_s` of sim time (or a fall); returns the monitor's summary."""
        wall_timeout_s = wall_timeout_s or 120.0 + 20.0 * duration_s
        self.spin_until(lambda: self.monitor.sim_time_s >= duration_s - 1e-9
                        or (stop_on_fall and self.monitor.fell_at_s is not None), wall_timeout_s)
        return self.monitor.summary()

    def close(self):
        with stopping.deferred():  # a stop signal now waits until the bag is complete
            if getattr(self, "recorder", None) is not None:
                self.recorder.close()  # a complete bag, summary and metadata.yaml
            for node in self._all_nodes():
                node.destroy_node()
            if hasattr(self, "executor"):
                self.executor.shutdown()
            if self.context.ok():
                self.context.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
