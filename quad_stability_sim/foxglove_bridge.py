"""quad-stability-foxglove: every ROS topic, live, over the Foxglove WebSocket protocol
(foxglove-sdk's server), as foxglove_bridge does on a full ROS install.

    quad-stability-foxglove [--port 8765] [--host 127.0.0.1] [--domain-id N] [--allow-remote]
                            [--use-sim-time]

In Foxglove: "Open connection", "Foxglove WebSocket", ws://HOST:PORT; then import the layout
config/foxglove_layout.json.

Topics are discovered as they appear (every discovery_period_s) and advertised with their ROS
type as a ros2msg schema: the .msg text with its dependencies, the very schema the bag
recorder writes (bag/schema.py). A topic is subscribed only while a client subscribes to it,
raw, and each message goes out as the CDR bytes that arrived, stamped with the receive time on
the node clock (sim time with --use-sim-time: then the server also sends /clock's time, the
protocol's Time capability). A topic whose last publisher went away is unadvertised.

Seen with foxglove-sdk 0.30.3: a client that subscribes the very moment a channel is
advertised can get the status "Unknown channel ID" (the advertisement went out before the
server registered the channel for that client); subscribing again works (test_foxglove does).

ROS traffic stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless --allow-remote;
ROS_DOMAIN_ID is --domain-id (default: $ROS_DOMAIN_ID, else 42), as with the launcher.
"""
import argparse
import os
import sys
import threading

import foxglove
from foxglove.websocket import Capability
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from quad_stability.nodes import stopping
from quad_stability.nodes.common import header_stamp_ns
from quad_stability_sim.bag import schema as bag_schema
from quad_stability_sim.bag.reader import BagError, get_message_class
from quad_stability_sim.bag.recorder import subscription_qos

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
DISCOVERY_PERIOD_S = 0.5
SYNC_PERIOD_S = 0.05  # a client's subscribe reaches ROS within this
QOS_DEPTH = 10


class Listener(foxglove.ServerListener):
    """The server's callbacks (its own thread): who subscribes to which channel."""

    def __init__(self, bridge):
        self.bridge = bridge

    def on_subscribe(self, client, channel):
        self.bridge.client_subscribed(client.id, channel.id, True)

    def on_unsubscribe(self, client, channel):
        self.bridge.client_subscribed(client.id, channel.id, False)


class FoxgloveBridgeNode(Node):
    """A Foxglove WebSocket server on host:port (port 0: any free one, see `port`) serving
    the ROS topics of this node's domain; add it to an executor, then close()."""

    def __init__(self, host=DEFAULT_HOST, port=DEFAULT_PORT, discovery_period_s=DISCOVERY_PERIOD_S,
                 qos_depth=QOS_DEPTH, **node_kwargs):
        super().__init__(node_kwargs.pop("node_name", "foxglove_bridge"), **node_kwargs)
        bag_schema.ensure_ament_prefix_path()
        self.qos_depth = int(qos_depth)
        self.fox = foxglove.Context()  # this bridge's channels and server only
        self.channels = {}  # topic -> (foxglove Channel, ROS type)
        self.topic_of_channel = {}  # channel id -> topic
        self.subscribers = {}  # channel id -> client ids (written by the server's thread)
        self.ros_subscriptions = {}  # topic -> rclpy subscription, while a client wants it
        self.skipped = {}  # topic -> reason (warned once)
        self._lock = threading.Lock()
        self.closed = False
        # the server's thread only marks; subscriptions are made in the executor's, within
        # SYNC_PERIOD_S (a timer, not a guard condition: rclpy's EventsExecutor has none)
        self._changed = threading.Event()
        self.sim_time = self.get_parameter("use_sim_time").value
        try:
            self.server = foxglove.start_server(
                name="quad_stability", host=host, port=port, context=self.fox, server_listener=Listener(self),
                capabilities=[Capability.Time] if self.sim_time else [])
        except Exception as e:
            super().destroy_node()
            raise OSError(f"cannot serve on {host}:{port}: {e}") from None
        self.port = self.server.port
        self._clock_sub = None
        if self.sim_time:  # the protocol's server time: the simulator's
            self._clock_sub = self.create_subscription(
                ClockMsg, "/clock", lambda data: self.server.broadcast_time(header_stamp_ns(data)),
                subscription_qos([], 1), raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(discovery_period_s, self.discover, clock=steady)
        self.create_timer(SYNC_PERIOD_S, self._on_sync_timer, clock=steady)
        self.discover()
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.port}")

    def _own(self, info) -> bool:
        return info.node_name == self.get_name() and info.node_namespace == self.get_namespace()

    def _publishers_of(self, topic):
        return [p for p in self.get_publishers_info_by_topic(topic) if not self._own(p)]

    def _skip(self, topic, reason):
        if topic not in self.skipped:
            self.skipped[topic] = reason
            self.get_logger().warn(f"not serving {topic}: {reason}")

    def discover(self):
        """Advertises the topics that have a publisher (other than this node), unadvertises
        those whose publishers are gone."""
        if self.closed:
            return
        present = set()
        for topic, types in self.get_topic_names_and_types():
            if any(part.startswith("_") for part in topic.split("/")) or not self._publishers_of(topic):
                continue  # hidden, or only subscribers (or only this node's /rosout)
            present.add(topic)
            if topic in self.channels or topic in self.skipped:
                continue
            if len(types) != 1:
                self._skip(topic, f"it has {len(types)} types ({', '.join(types)})")
                continue
            try:
                get_message_class(types[0])
                schema = bag_schema.ros2msg_schema(types[0])
            except (BagError, bag_schema.SchemaError) as e:
                self._skip(topic, str(e))
                continue
            type_name = bag_schema.normalize_type_name(types[0])
            channel = foxglove.Channel(topic, message_encoding="cdr", context=self.fox, schema=foxglove.Schema(
                name=type_name, encoding="ros2msg", data=schema.encode("utf-8")))
            with self._lock:
                self.channels[topic] = (channel, type_name)
                self.topic_of_channel[channel.id()] = topic
            self.get_logger().info(f"serving {topic} [{type_name}]")
        for topic in [t for t in self.channels if t not in present]:
            self._drop(topic)
        self.sync_subscriptions()

    def _drop(self, topic):
        sub = self.ros_subscriptions.pop(topic, None)
        if sub is not None:
            self.destroy_subscription(sub)
        channel, _ = self.channels.pop(topic)
        with self._lock:
            self.topic_of_channel.pop(channel.id(), None)
            self.subscribers.pop(channel.id(), None)
        channel.close()  # unadvertised to the clients
        self.get_logger().info(f"{topic} has no publisher any more: unadvertised")

    def client_subscribed(self, client_id, channel_id, subscribed):
        """From the server's thread."""
        with self._lock:
            clients = self.subscribers.setdefault(channel_id, set())
            (clients.add if subscribed else clients.discard)(client_id)
        self._changed.set()

    def _on_sync_timer(self):
        if self._changed.is_set():
            self._changed.clear()
            self.sync_subscriptions()

    def sync_subscriptions(self):
        """A raw ROS subscription for each channel with a client, none for the others."""
        if self.closed:
            return
        with self._lock:
            wanted = {self.topic_of_channel[c] for c, clients in self.subscribers.items()
                      if clients and c in self.topic_of_channel}
        for topic in [t for t in self.ros_subscriptions if t not in wanted]:
            self.destroy_subscription(self.ros_subscriptions.pop(topic))
        for topic in wanted - set(self.ros_subscriptions):
            channel, type_name = self.channels[topic]
            qos = subscription_qos([p.qos_profile for p in self._publishers_of(topic)], self.qos_depth)
            self.ros_subscriptions[topic] = self.create_subscription(
                get_message_class(type_name), topic, lambda data, ch=channel: self.forward(ch, data), qos, raw=True)

    def forward(self, channel, data):
        channel.log(data, log_time=self.get_clock().now().nanoseconds)

    def close(self):
        if self.closed:
            return
        self.closed = True
        self.server.stop()
        for sub in list(self.ros_subscriptions.values()):
            self.destroy_subscription(sub)
        self.ros_subscriptions.clear()
        for channel, _ in self.channels.values():
            channel.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def parse_args(argv):
    from quad_stability_sim.launcher import DEFAULT_DOMAIN_ID, _domain_id
    p = argparse.ArgumentParser(prog="quad-stability-foxglove", description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT})")
    p.add_argument("--host", default=DEFAULT_HOST, help=f"address to listen on (default {DEFAULT_HOST}; "
                                                        "0.0.0.0 for every interface)")
    p.add_argument("--domain-id", type=_domain_id, default=_domain_id(os.environ.get("ROS_DOMAIN_ID", DEFAULT_DOMAIN_ID)),
                   help=f"ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else {DEFAULT_DOMAIN_ID})")
    p.add_argument("--allow-remote", action="store_true",
                   help="do not set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (by default discovery stays on this host)")
    p.add_argument("--use-sim-time", action="store_true",
                   help="log times and the server's time from /clock (the simulator's sim time)")
    args = p.parse_args(argv)
    if not 0 <= args.port <= 65535:
        p.error(f"--port must be in [0, 65535], got {args.port}")
    return args


def main(argv=None) -> int:
    stop = stopping.install()  # first: from here on SIGINT / SIGTERM only set the flag
    args = parse_args(sys.argv[1:] if argv is None else argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    if not args.allow_remote:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    context = Context()
    context.init()
    bridge = None
    try:
        try:
            bridge = FoxgloveBridgeNode(host=args.host, port=args.port, context=context,
                                        parameter_overrides=[Parameter("use_sim_time", value=args.use_sim_time)])
        except OSError as e:
            print(f"quad-stability-foxglove: error: {e}", file=sys.stderr)
            return 2
        print(f"quad-stability-foxglove: serving ROS domain {args.domain_id} on ws://{args.host}:{bridge.port} "
              "(Foxglove: Open connection, Foxglove WebSocket; layout config/foxglove_layout.json)", flush=True)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(bridge)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        return 0
    finally:
        if bridge is not None:
            bridge.destroy_node()
        if context.ok():
            context.shutdown()


if __name__ == "__main__":
    sys.exit(main())
