"""A robot's namespace: the ROS arguments that put one robot's nodes in it, with a clock of its own.

Every topic and service name of the nodes is relative, so `-r __ns:=/robot1` moves
them all under /robot1. The one absolute name is /clock (rclpy's time source
subscribes to it, and the simulator publishes it): with a second simulator on the
same domain each robot remaps it to /<ns>/clock, or the two would step each other's
nodes. ros_arguments() gives both rules; the launcher, the in-process stack and the
bag recorder use it.
"""


def normalize(text: str) -> str:
    """'robot1' or '/robot1' -> '/robot1'; '' or '/' -> '/' (the root). ValueError for a bad name."""
    # imported here: the launcher parses its arguments before it imports rclpy (nodes/stopping.py)
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace
    ns = "/" + text.strip().strip("/") if text.strip().strip("/") else "/"
    try:
        validate_namespace(ns)
    except InvalidNamespaceException as e:
        raise ValueError(f"bad namespace {text!r}: {str(e).splitlines()[0]}") from None
    return ns


def ros_arguments(namespace: str | None) -> list:
    """The remapping rules (after --ros-args) for a node of the robot in `namespace`; none at the root."""
    if namespace is None or normalize(namespace) == "/":
        return []
    ns = normalize(namespace)
    return ["-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]


def clock_topic(namespace: str | None) -> str:
    """The clock's topic as the nodes of the robot in `namespace` resolve it (ros_arguments' rule)."""
    return "/clock" if namespace is None or normalize(namespace) == "/" else f"{normalize(namespace)}/clock"
