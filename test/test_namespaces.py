"""Two robots in two namespaces on one domain, each with its own simulator, walk independently.

Two in-process stacks (two rclpy contexts: two DDS participants that would hear each
other on any shared name) in /robot_a and /robot_b, stepped in turn on this thread.
Robot A walks forward, robot B walks sideways; B starts half a second of sim time
after A, so that a node on the other robot's clock would be seen. Asserted from each
robot's own ground truth (its own pybullet world) that each did what its own command
asked, from the ROS graph that no node names a topic or service outside its robot's
namespace, and from each node's clock that it runs on its own simulator's time.
"""
import os
import time

import numpy as np
import pytest

import domains

from quad_stability.nodes.namespace import normalize, ros_arguments
from quad_stability_sim.monitor import CommandStep

WALK_S = 3.0  # sim time of robot B (robot A runs HEAD_START_S more)
HEAD_START_S = 0.5
SPEED = 0.1  # m/s
SHARED = {"/rosout", "/parameter_events"}  # every rclpy node's, on purpose absolute


def domain() -> str:
    return str(domains.domain("namespaces"))


def test_namespace_arguments():
    assert normalize("robot1") == normalize("/robot1/") == "/robot1"
    assert normalize("") == normalize("/") == "/"
    assert ros_arguments("robot1") == ["-r", "__ns:=/robot1", "-r", "/clock:=/robot1/clock"]
    assert ros_arguments("/") == [] and ros_arguments(None) == []
    for bad in ("1robot", "ro bot", "a//b"):
        with pytest.raises(ValueError, match="bad namespace"):
            normalize(bad)
    from quad_stability_sim import launcher
    args = launcher.parse_args(["--namespace", "robot1", "--gait", "trot"])
    argv = launcher.child_argv("gait_scheduler", "/p.yaml", args)
    assert argv[argv.index("--ros-args"):][:7] == ["--ros-args", "--params-file", "/p.yaml", "-r", "__ns:=/robot1",
                                                   "-r", "/clock:=/robot1/clock"]
    assert "--namespace" in launcher.recorder_argv("/bag", args.namespace)
    with pytest.raises(SystemExit) as stop:
        launcher.parse_args(["--namespace", "1robot"])
    assert stop.value.code == 2


def spin_both(stacks, condition, wall_timeout_s):
    deadline = time.monotonic() + wall_timeout_s
    while time.monotonic() < deadline and not condition():
        for stack in stacks:
            stack.executor.spin_once(timeout_sec=0.0005)
    return condition()


def names_of(node):
    """Every topic and service name `node` publishes, subscribes to or serves, fully qualified."""
    ns, name = node.get_namespace(), node.get_name()
    names = set()
    for query in (node.get_publisher_names_and_types_by_node, node.get_subscriber_names_and_types_by_node,
                  node.get_service_names_and_types_by_node, node.get_client_names_and_types_by_node):
        names |= {topic for topic, _ in query(name, ns)}
    return names


@pytest.fixture(scope="module")
def two_robots():
    with pytest.MonkeyPatch.context() as env:
        env.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env.setenv("ROS_DOMAIN_ID", domain())
        yield from _two_robots()


def _two_robots():
    from quad_stability_sim.stack import InProcessStack
    a = InProcessStack(namespace="robot_a", gait="walk", schedule=[CommandStep(0.0, SPEED, 0.0, 0.0)])
    b = None
    try:
        b = InProcessStack(namespace="robot_b", gait="walk", schedule=[CommandStep(0.0, 0.0, SPEED, 0.0)])
        assert a.spin_until(lambda: a.monitor.sim_time_s >= HEAD_START_S, 120.0), "robot A did not start"
        assert spin_both([a, b], lambda: b.monitor.sim_time_s >= WALK_S or a.monitor.fell_at_s is not None
                         or b.monitor.fell_at_s is not None, 240.0), "the two robots did not get to the end"
        yield a, b
    finally:
        if b is not None:
            b.close()
        a.close()


def test_each_robot_does_what_its_own_command_asks(two_robots):
    for stack, (dx_want, dy_want) in zip(two_robots, [(SPEED, 0.0), (0.0, SPEED)]):
        s = np.array(stack.monitor.samples)  # its own simulator's ground truth: t, x, y, ...
        assert stack.monitor.fell_at_s is None, stack.namespace
        late = s[:, 0] >= s[-1, 0] - 2.0  # the last 2 s of walking
        t, x, y = s[late, 0], s[late, 1], s[late, 2]
        vx, vy = (x[-1] - x[0]) / (t[-1] - t[0]), (y[-1] - y[0]) / (t[-1] - t[0])
        assert vx == pytest.approx(dx_want, abs=0.05) and vy == pytest.approx(dy_want, abs=0.05), \
            (stack.namespace, vx, vy)


def test_no_topic_or_service_leaves_its_robots_namespace(two_robots):
    for stack in two_robots:
        ns = stack.namespace + "/"
        for node in list(stack.nodes.values()) + [stack.monitor]:
            names = names_of(node)
            assert names, node.get_name()
            outside = sorted(n for n in names - SHARED if not n.startswith(ns))
            assert not outside, (node.get_fully_qualified_name(), outside)
        assert stack.nodes["pybullet_sim"].clock_pub.topic_name == ns + "clock"
        assert ns + "cmd_vel" in names_of(stack.nodes["gait_scheduler"])


def test_every_node_runs_on_its_own_simulators_clock(two_robots):
    a, b = two_robots
    sim_ns = {s.namespace: s.nodes["pybullet_sim"].tick * s.nodes["pybullet_sim"].tick_ns for s in two_robots}
    assert sim_ns[a.namespace] - sim_ns[b.namespace] > 0.3e9  # the head start: a crossed clock shows
    for stack, other in ((a, b), (b, a)):
        for name, node in stack.nodes.items():
            if name == "pybullet_sim":
                continue  # the clock itself (steady time)
            now_ns = node.get_clock().now().nanoseconds
            if name == "state_publisher":  # idle while /tf has no subscriber (none here): no stamps come
                assert node.joints_sub is None and now_ns == 0, (stack.namespace, now_ns)
                continue
            assert abs(now_ns - sim_ns[stack.namespace]) <= 20_000_000, (stack.namespace, name, now_ns, sim_ns)


def test_two_launchers_with_namespaces_share_a_domain(tmp_path):
    """quad-stability-launch --namespace: robot A in separate processes, robot B in-process, at
    the same time on one domain; each summary is its own command's. (Recording one of two robots
    on a domain lost messages in some runs under load, in either mode: not yet understood, see the
    docs/running.md, Namespaces; a namespaced bag is tested alone below.)"""
    import json
    import subprocess
    import sys
    from quad_stability_sim.bag.reader import BagReader
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=domain(), PYTHONUNBUFFERED="1")
    common_args = ["--domain-id", domain(), "--duration", "3", "--progress", "0"]
    runs = {
        "a": ["--namespace", "robot_a", "--cmd", f"0:{SPEED},0,0"],
        "b": ["--namespace", "/robot_b", "--cmd", f"0:0,{SPEED},0", "--in-process"],
    }
    procs = {k: subprocess.Popen([sys.executable, "-m", "quad_stability_sim.launcher", *common_args, *extra,
                                  "--out", str(tmp_path / k)], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True) for k, extra in runs.items()}
    outputs = {k: p.communicate(timeout=180)[0] for k, p in procs.items()}
    for k, p in procs.items():
        assert p.returncode == 0, outputs[k]
    want = {"a": (SPEED, 0.0), "b": (0.0, SPEED)}
    for k, (vx, vy) in want.items():
        summary = json.loads((tmp_path / k / "summary.json").read_text())
        assert not summary["fell"], outputs[k]
        got = summary["mean_velocity"]
        assert got["vx"] == pytest.approx(vx, abs=0.05) and got["vy"] == pytest.approx(vy, abs=0.05), (k, got)


def test_a_namespaced_recording_holds_that_robots_topics_and_every_tick(tmp_path):
    """quad-stability-launch --namespace --record (in-process): the bag holds /robot_c/... only,
    every tick from the first, and the report reads it. A domain of its own: right after the
    two-robot test, in its domain and namespace, the same recording lost ticks 9-1400 (stale
    participants of the exited processes still in discovery, probably; see docs/running.md,
    Namespaces)."""
    import json
    import subprocess
    import sys
    from quad_stability_sim.bag.reader import BagReader
    from quad_stability_sim.report import report_dir
    from quad_stability.nodes import common
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domains.domain("namespaces_bag")), PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, "-m", "quad_stability_sim.launcher", "--domain-id", str(domains.domain("namespaces_bag")), "--duration", "3",
                           "--progress", "0", "--namespace", "robot_c", "--cmd", f"0:0,{SPEED},0", "--in-process",
                           "--record", str(tmp_path / "bag"), "--out", str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    counts = BagReader(str(tmp_path / "bag")).topic_counts()
    assert all(t.startswith("/robot_c/") for t in counts), counts
    bag = BagReader(str(tmp_path / "bag"))
    ticks = sorted(common.header_stamp_ns(m.data) // 2_000_000
                   for m in bag.messages(topics=["/robot_c/joint_states"], decode=False))
    assert ticks == list(range(len(ticks))) and len(ticks) >= 1500, ticks[:5]  # every tick from 0, once each
    metrics = report_dir(tmp_path, out_dir=tmp_path / "report", plots=False, render=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert metrics["ticks"] > 1000 and metrics["distance_m"] == pytest.approx(summary["distance_m"], abs=0.02)


def test_the_report_finds_the_robots_namespace_in_a_bag():
    from quad_stability_sim.report import bag_namespace
    assert bag_namespace(["/ground_truth/odom", "/odom"]) == ""
    assert bag_namespace(["/robot_a/ground_truth/odom", "/robot_a/odom", "/rosout"]) == "/robot_a"
    assert bag_namespace(["/odom"]) == ""  # no ground truth: the report says what is missing
    with pytest.raises(ValueError, match="several robots"):
        bag_namespace(["/robot_a/ground_truth/odom", "/robot_b/ground_truth/odom"])
