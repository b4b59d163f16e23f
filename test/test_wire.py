"""wire.FixedLayout: the CDR bytes a 500 Hz publisher sends, written in place.

Oracles: rclpy's own deserialisation of the bytes (the message must equal the one built the
typed way from the same numbers), the bytes a typed publish puts on the wire (the length must
be theirs), and rosbags, a strict reader (it rejects a message with bytes left over).
"""
import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory

from quad_stability.nodes import common, wire
from quad_stability.nodes.conversions import (joint_command_msg, joint_state_msg, odometry_msg, odometry_msg_in_base,
                                              plan_msg, set_quaternion, set_vector3)
from quad_stability_msgs.msg import JointCommand
from test_nodes import spin_until

NS = 1_798_081_900_123_456_789  # a stamp with every part of sec and nanosec in use


def imu_fill(stamp, quat, gyro, accel):
    msg = Imu()
    msg.header.frame_id = "imu_link"
    msg.header.stamp = stamp
    msg.orientation_covariance = np.full(9, 1e-4)
    set_quaternion(msg.orientation, quat)
    set_vector3(msg.angular_velocity, gyro)
    set_vector3(msg.linear_acceleration, accel)
    return msg


# (message type, rosbags type name, fill, sizes): the five the nodes publish every tick
LAYOUTS = {
    "joint_commands": (JointCommand, None, lambda st, *a: joint_command_msg(st, *a), [12] * 5),
    "joint_states": (JointState, "sensor_msgs/msg/JointState", lambda st, *a: joint_state_msg(st, *a), [12] * 3),
    "imu": (Imu, "sensor_msgs/msg/Imu", imu_fill, [4, 3, 3]),
    "odom": (Odometry, "nav_msgs/msg/Odometry", lambda st, *a: odometry_msg_in_base(st, *a), [3, 4, 3, 3]),
    "plan": (JointTrajectory, "trajectory_msgs/msg/JointTrajectory", lambda st, *a: plan_msg(st, *a),
             [3, 3, 3, 1, 1, 12, 12, 12]),
}


def random_arrays(sizes, seed):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=n) * 10.0 for n in sizes]


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_the_bytes_are_the_message_built_the_typed_way(name):
    msg_type, rosbags_name, fill, sizes = LAYOUTS[name]
    layout = wire.FixedLayout(fill, sizes)
    for seed in range(3):  # written again in place: each tick's numbers, none of the last tick's
        arrays = random_arrays(sizes, seed)
        raw = layout.encode(NS + seed, *arrays)
        assert deserialize_message(raw, msg_type) == fill(common.time_msg(NS + seed), *arrays)
        assert len(raw) == wire.cdr_size(fill(common.time_msg(NS), *arrays))
        if rosbags_name:  # a strict reader takes them as they are
            decoded = common._typestore().deserialize_cdr(raw, rosbags_name)
            assert common.stamp_ns(decoded.header.stamp) == NS + seed


def test_the_length_is_the_one_a_typed_publish_sends(ctx):
    """serialize_message gives a JointTrajectory 4 bytes too many; the layout's bytes are as long
    as what rclpy's typed publish puts on the wire, for each message."""
    from rclpy.node import Node
    node = Node("wire_lengths", context=ctx)
    received = {}
    publishers = {}
    for name, (msg_type, _, _, _) in LAYOUTS.items():
        node.create_subscription(msg_type, f"wire_{name}", lambda raw, n=name: received.setdefault(n, raw),
                                 common.QOS_STREAM, raw=True)
        publishers[name] = node.create_publisher(msg_type, f"wire_{name}", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: all(p.get_subscription_count() for p in publishers.values()), 5.0)
        for name, (_, _, fill, sizes) in LAYOUTS.items():
            publishers[name].publish(fill(common.time_msg(NS), *random_arrays(sizes, 7)))
        assert spin_until(executor, lambda: len(received) == len(LAYOUTS), 5.0)
        for name, (_, _, fill, sizes) in LAYOUTS.items():
            assert len(wire.FixedLayout(fill, sizes).encode(NS, *random_arrays(sizes, 7))) == len(received[name]), name
    finally:
        executor.shutdown()
        node.destroy_node()


def test_a_fill_that_changes_or_drops_a_number_is_refused():
    # odometry_msg turns the world velocity into the base frame: not the numbers on the wire
    with pytest.raises(ValueError, match="not copied unchanged"):
        wire.FixedLayout(lambda st, *a: odometry_msg(st, *a), [3, 4, 3, 3])
    # a fill that leaves the yaw rate out
    with pytest.raises(ValueError, match=r"numbers \[10\]"):
        wire.FixedLayout(lambda st, p, v, a, yaw, yaw_rate, *feet: plan_msg(st, p, v, a, yaw, [0.0], *feet),
                         [3, 3, 3, 1, 1, 12, 12, 12])


def test_encode_refuses_arrays_of_the_wrong_size():
    layout = wire.FixedLayout(lambda st, *a: joint_state_msg(st, *a), [12] * 3)
    with pytest.raises(ValueError, match="11 numbers for a field of 12"):
        layout.encode(NS, np.zeros(12), np.zeros(11), np.zeros(12))
    with pytest.raises(ValueError, match="1 numbers for a field of 12"):  # no broadcasting of a scalar
        layout.encode(NS, np.zeros(12), 0.0, np.zeros(12))
    with pytest.raises(ValueError, match="2 arrays for 3 fields"):
        layout.encode(NS, np.zeros(12), np.zeros(12))


def test_the_decoder_reads_a_plan_with_rosbags_not_rclpy():
    """The controller takes /plan/reference decoded (common.cdr_decoder): rosbags reads the bytes
    the planner sends, without falling back to rclpy's slower message."""
    _, _, fill, sizes = LAYOUTS["plan"]
    arrays = random_arrays(sizes, 3)
    decoded = common.cdr_decoder(JointTrajectory)(wire.FixedLayout(fill, sizes).encode(NS, *arrays))
    assert type(decoded).__module__.startswith("rosbags")
    np.testing.assert_array_equal(decoded.points[0].velocities, fill(common.time_msg(NS), *arrays).points[0].velocities)
