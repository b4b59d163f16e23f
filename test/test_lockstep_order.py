"""Lockstep does not depend on the order in which DDS delivers the topics of a tick.

The simulator publishes /joint_states before /imu/data, but DDS keeps order only
within one topic: under CPU load a node can get tick k's IMU (and gait) before
tick k's joint states. These tests deliver them in the adversarial order and
check that every tick is computed from the same inputs as in the plain order.
"""
import json
import random
import subprocess
import sys
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from quad_stability.nodes import common
from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.stack import InProcessStack
import domains
from test_launcher import REPO, launcher_argv, ros_env

TICK_NS = 2_000_000
WALK = [CommandStep(0.0, 0.1, 0.0, 0.0, "walk")]


def bus_stamps(n_ticks, drop, delay, seed):
    """The stamps (in ticks) of the /joint_states message the simulator sends at each tick: the
    newest sample delivered by a bus that loses a share `drop` and delays by `delay` ticks."""
    rng = random.Random(seed)
    kept = [k == 0 or rng.random() >= drop for k in range(n_ticks)]  # sample k survives the bus
    out, newest = [], 0
    for k in range(n_ticks):
        due = k if k == 0 else k - delay  # the sample this tick delivers, if it was not lost
        if due >= 0 and kept[due]:
            newest = max(newest, due)
        out.append(newest)
    return out


def interleave(streams, rng, max_lead=3):
    """The messages of `streams` ({topic: [(tick, stamp ticks)]}) in a random order that keeps each
    topic's own order (as DDS does) and lets no topic run more than max_lead ticks ahead."""
    pos = {t: 0 for t in streams}
    out = []
    while any(pos[t] < len(s) for t, s in streams.items()):
        slowest = min(pos[t] for t in streams if pos[t] < len(streams[t]))
        ready = [t for t in streams if pos[t] < len(streams[t]) and pos[t] <= slowest + max_lead]
        t = rng.choice(ready)
        out.append((t, streams[t][pos[t]]))
        pos[t] += 1
    return out


def message(stamp_ticks, tick):
    m = JointState()
    m.header.stamp = common.time_msg(stamp_ticks * TICK_NS)
    m.name = [f"sent at {tick}"]  # only for the check: the rule must not read it
    return m


def run_sync(order, max_age_ticks):
    sync = common.StampSync(["imu", "gait"], per_tick=["joints"], tick_ns=TICK_NS, max_age_ns=max_age_ticks * TICK_NS)
    done = []
    for topic, (tick, stamp) in order:
        result = sync.put(topic, message(stamp, tick))
        if result is not None:
            ns, m = result
            done.append((ns // TICK_NS, m["joints"].name[0], common.stamp_ns(m["joints"].header.stamp) // TICK_NS))
    return done


@pytest.mark.parametrize("drop,delay", [(0.0, 0), (0.1, 0), (0.1, 3), (0.3, 2)])
def test_per_tick_joint_states_pair_tick_k_with_the_message_sent_at_tick_k_in_any_delivery_order(drop, delay):
    n = 300
    joints = bus_stamps(n, drop, delay, seed=7)
    streams = {"joints": [(k, joints[k]) for k in range(n)], "imu": [(k, k) for k in range(n)],
               "gait": [(k, k) for k in range(n)]}
    plain = run_sync([(t, streams[t][k]) for k in range(n) for t in ("joints", "imu", "gait")], max_age_ticks=25)
    assert plain == [(k, f"sent at {k}", joints[k]) for k in range(n)]
    for seed in range(20):
        rng = random.Random(seed)
        shuffled = run_sync(interleave(streams, rng), max_age_ticks=25)
        # each topic in order: a tick's last input comes before the next tick's, so every tick
        # completes, in order, each with the message sent at its tick
        assert shuffled == plain, seed
    # joint states always after the rest of the tick: every tick, each with its own message
    adversarial = [(t, streams[t][k]) for k in range(n) for t in ("imu", "gait", "joints")]
    assert run_sync(adversarial, max_age_ticks=25) == plain


def test_per_tick_sample_older_than_max_age_does_not_complete_the_tick():
    sync = common.StampSync(["imu"], per_tick=["joints"], tick_ns=TICK_NS, max_age_ns=2 * TICK_NS)
    for k, stamp in enumerate([0, 1, 1, 1, 1, 5]):
        sync.put("imu", message(k, k))
        result = sync.put("joints", message(stamp, k))
        assert (result is not None) == (k - stamp <= 2), k
    # the count recovers from lost messages: a sample is never sent before it is taken
    assert sync.put("joints", message(9, 9)) is None and sync.last_per_tick_ns["joints"] == 9 * TICK_NS
    assert sync.put("imu", message(9, 9))[0] == 9 * TICK_NS
    # a rejected one (validate.InputGuard: older than the last counted, or malformed) is not put:
    # the next one, of its own tick, takes that tick's place
    assert sync.older("joints", 8 * TICK_NS) and not sync.older("joints", 9 * TICK_NS)
    assert sync.put("imu", message(10, 10)) is None and sync.put("imu", message(11, 11)) is None
    assert sync.put("joints", message(11, 11))[0] == 11 * TICK_NS  # tick 10's was rejected: 11's is 11's


# -- the whole stack, in process, with /joint_states delivered after the tick's other inputs --

def deliver_joint_states_last(node, trigger_topic):
    """Holds the n-th /joint_states message (the one of tick n) of `node` until its `trigger_topic`
    message of tick n has been handled: the order DDS may deliver under load."""
    subs = {s.topic_name: s for s in node.subscriptions}
    joints, trigger = subs["/joint_states"], subs[trigger_topic]
    on_joints, on_trigger = joints.callback, trigger.callback
    state = {"count": 0, "trigger_ns": -1, "held": [], "late": 0}

    def release():
        while state["held"] and state["held"][0][0] <= state["trigger_ns"]:
            on_joints(state["held"].pop(0)[1])

    def joints_cb(msg):
        state["held"].append((state["count"] * TICK_NS, msg))
        state["count"] += 1
        state["late"] += state["held"][-1][0] > state["trigger_ns"]
        release()

    def trigger_cb(msg):
        on_trigger(msg)
        state["trigger_ns"] = max(state["trigger_ns"], common.header_stamp_ns(msg))  # raw: CDR bytes
        release()

    joints.callback, trigger.callback = joints_cb, trigger_cb
    return state


def walk(adversarial, sim_overrides, duration_s=1.0):
    with InProcessStack(schedule=WALK, overrides={"pybullet_sim": sim_overrides}) as stack:
        held = []
        if adversarial:
            held = [deliver_joint_states_last(stack.nodes[name], trigger) for name, trigger in
                    (("state_estimator", "/imu/data"), ("grf_controller", "/imu/data"), ("com_planner", "/odom"))]
        summary = stack.run(duration_s)
        truth = np.array(stack.monitor.samples)
        sim = stack.nodes["pybullet_sim"]
        assert sim.deadline_misses == 0
        assert stack.nodes["grf_controller"].counts["ticks"] >= duration_s * 500
        if adversarial:  # the reordering did happen, at (nearly) every tick
            assert all(h["late"] > 0.9 * duration_s * 500 for h in held), [h["late"] for h in held]
    return summary, truth


@pytest.mark.parametrize("faults", [{}, {"joint_states_drop_fraction": 0.1, "joint_states_delay_s": 0.005}],
                         ids=["no faults", "10 % lost, 5 ms late"])
def test_the_stack_is_the_same_when_joint_states_come_after_the_rest_of_the_tick(faults):
    _, plain = walk(False, faults)
    _, reordered = walk(True, faults)
    assert plain.shape == reordered.shape
    np.testing.assert_allclose(reordered, plain, rtol=0, atol=1e-9)


# -- one process per node on a machine kept busy, against the in-process stack --

SUMMARY_FIGURES = ("distance_m", "min_height_m", "max_tilt_rad")


def test_multi_process_lockstep_under_cpu_load_is_the_in_process_run(tmp_path):
    """Two CPU burners (this machine has two cores) make the node processes wait for the CPU at
    random, so topics reach them in varying order and the monitor falls behind."""
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        out = tmp_path / "out"
        result = subprocess.run(launcher_argv("--duration", "1.5", "--out", str(out), "--cmd", "0:0.1,0,0,walk",
                                              "--domain-id", str(domains.domain("lockstep_order"))),
                                env=ros_env(domains.domain("lockstep_order")), cwd=REPO, capture_output=True, text=True, timeout=400)
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()
    assert result.returncode == 0, result.stdout + result.stderr
    multi = json.loads((out / "summary.json").read_text())
    with InProcessStack(schedule=WALK) as stack:
        single = stack.run(1.5)
    for key in SUMMARY_FIGURES:
        assert multi[key] == pytest.approx(single[key], rel=0, abs=1e-9), key
    for c in ("vx", "vy", "wz"):
        assert multi["mean_velocity"][c] == pytest.approx(single["mean_velocity"][c], rel=0, abs=1e-9), c
    # lockstep: no tick stepped without its command, no sample of the summary lost
    assert multi["deadline_misses"] == 0 and multi.get("ground_truth_samples_missed") == 0


@pytest.mark.parametrize("executor", ["events", "single"])
def test_a_stalled_process_is_no_missed_deadline(executor):
    """The whole in-process stack stops for 0.5 s right after the simulator sent a tick's sensors
    (as when others take the CPU), longer than lockstep_timeout_s: nobody's command is late."""
    overrides = {"pybullet_sim": {"lockstep_timeout_s": 0.2}}
    with InProcessStack(schedule=WALK, overrides=overrides, executor=executor) as stack:
        sim = stack.nodes["pybullet_sim"]
        publish_sensors = sim.publish_sensors

        def stalling(first_time=True):
            publish_sensors(first_time)
            if sim.tick == 100:
                time.sleep(0.5)

        sim.publish_sensors = stalling
        summary = stack.run(0.4)
        assert summary["sim_time_s"] >= 0.4 - 1e-9
        assert sim.deadline_misses == 0
