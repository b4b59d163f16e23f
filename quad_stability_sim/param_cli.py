"""quad-stability-param: a running node's parameters, as `ros2 param` (not installable here) does.

    quad-stability-param list NODE
    quad-stability-param get NODE NAME
    quad-stability-param set NODE NAME VALUE
    quad-stability-param describe NODE NAME

Through the node's rcl_interfaces services (/NODE/list_parameters, get_parameters,
set_parameters, describe_parameters). VALUE is read as YAML, as `ros2 param set`
reads it: `0.27` a double, `7` an integer, `true` a bool, `[60, 60, 60]` an array,
anything else a string; one difference: a list that mixes integers and doubles is a
double array here (ros2 param makes it a string). `get` of a parameter declared without
a value (a per-gait form such as walk.kp_swing before it is set) prints "Parameter not
set.". Exit codes: 0 done, 1 refused or not declared (the node's reason printed), 2 a
usage error or no such node within
--timeout seconds. ROS_DOMAIN_ID is --domain-id (default: $ROS_DOMAIN_ID, else 42) and
discovery stays on this host unless --allow-remote, as with the launcher.
"""
import argparse
import os
import sys

import yaml

from quad_stability_sim.launcher import DEFAULT_DOMAIN_ID, _domain_id

USAGE_ERROR, REFUSED = 2, 1

# ParameterType constants -> (name, field of ParameterValue)
_TYPES = {1: ("bool", "bool_value"), 2: ("integer", "integer_value"), 3: ("double", "double_value"),
          4: ("string", "string_value"), 5: ("byte array", "byte_array_value"),
          6: ("bool array", "bool_array_value"), 7: ("integer array", "integer_array_value"),
          8: ("double array", "double_array_value"), 9: ("string array", "string_array_value")}


def parameter_value(text: str):
    """The rcl_interfaces/ParameterValue `ros2 param set` makes of a command-line VALUE."""
    from rcl_interfaces.msg import ParameterType, ParameterValue
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    out = ParameterValue()
    if isinstance(value, bool):
        out.type, out.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        out.type, out.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        out.type, out.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, list) and value and all(isinstance(v, bool) for v in value):
        out.type, out.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, value
    elif isinstance(value, list) and value and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        out.type, out.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
    elif isinstance(value, list) and value and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   for v in value):
        out.type, out.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, [float(v) for v in value]
    elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        out.type, out.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, value
    else:
        out.type, out.string_value = ParameterType.PARAMETER_STRING, value if isinstance(value, str) else text
    return out


def format_value(value) -> str:
    """A ParameterValue as `ros2 param get` prints it ("Double value is: 0.27")."""
    if value.type not in _TYPES:
        return "Parameter not set."
    name, field = _TYPES[value.type]
    v = getattr(value, field)
    if value.type >= 5:
        return f"{name.split()[0].capitalize()} values are: {list(v)}"
    return f"{name.capitalize()} value is: {str(v).lower() if value.type == 1 else v}"


def parse_args(argv):
    p = argparse.ArgumentParser(prog="quad-stability-param", description=__doc__.split("\n\n")[0])
    p.add_argument("--domain-id", type=_domain_id, default=_domain_id(os.environ.get("ROS_DOMAIN_ID", DEFAULT_DOMAIN_ID)),
                   help=f"ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else {DEFAULT_DOMAIN_ID})")
    p.add_argument("--allow-remote", action="store_true",
                   help="do not set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (by default discovery stays on this host)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="wait this long (wall s) for the node's parameter services (default 5)")
    sub = p.add_subparsers(dest="verb", required=True)
    sub.add_parser("list", help="the node's parameter names").add_argument("node")
    for verb, text in (("get", "a parameter's value"), ("describe", "a parameter's descriptor")):
        q = sub.add_parser(verb, help=text)
        q.add_argument("node")
        q.add_argument("name")
    q = sub.add_parser("set", help="set a parameter (VALUE as YAML)")
    q.add_argument("node")
    q.add_argument("name")
    q.add_argument("value")
    return p.parse_args(argv)


def node_path(name: str) -> str:
    return name if name.startswith("/") else "/" + name


class ParamClient:
    """The four parameter services of one node, from a node of its own."""

    def __init__(self, ros_node, target: str):
        from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
        self.node, self.target = ros_node, target
        self.types = {"list": ListParameters, "get": GetParameters, "set": SetParameters,
                      "describe": DescribeParameters}
        self.clients = {}

    def call(self, verb: str, request, timeout_s: float):
        """The service's response, or None when it is not there within timeout_s."""
        import rclpy
        service = {"list": "list_parameters", "get": "get_parameters", "set": "set_parameters",
                   "describe": "describe_parameters"}[verb]
        client = self.node.create_client(self.types[verb], f"{self.target}/{service}")
        if not client.wait_for_service(timeout_sec=timeout_s):
            return None
        future = client.call_async(request)
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=timeout_s)
        return future.result() if future.done() else None


def run(args) -> int:
    import rclpy
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters

    target = node_path(args.node)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    if not args.allow_remote:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rclpy.init(args=[])
    try:
        node = rclpy.create_node(f"quad_stability_param_{os.getpid()}")
        client = ParamClient(node, target)
        if args.verb == "list":
            request = ListParameters.Request()
        elif args.verb == "get":
            request = GetParameters.Request(names=[args.name])
        elif args.verb == "describe":
            request = DescribeParameters.Request(names=[args.name])
        else:
            request = SetParameters.Request(parameters=[ParameterMsg(name=args.name,
                                                                     value=parameter_value(args.value))])
        response = client.call(args.verb, request, args.timeout)
        if response is None:
            print(f"error: node {target} not found (no answer from its parameter services within "
                  f"{args.timeout:g} s on ROS domain {args.domain_id})", file=sys.stderr)
            return USAGE_ERROR
        return report(args, target, response)
    finally:
        rclpy.shutdown()


def report(args, target, response) -> int:
    if args.verb == "list":
        for name in sorted(response.result.names):
            print(name)
        return 0
    if args.verb == "set":
        result = response.results[0]
        if result.successful:
            print("Set parameter successful")
            return 0
        print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
        return REFUSED
    if args.verb == "get":
        value = response.values[0] if response.values else None
        if value is None:  # not declared (a declared one without a value, such as walk.kp_swing: "not set")
            print(f"error: {target} has no parameter '{args.name}'", file=sys.stderr)
            return REFUSED
        print(format_value(value))
        return 0
    d = response.descriptors[0] if response.descriptors else None
    if d is None or d.type not in _TYPES:
        print(f"error: {target} has no parameter '{args.name}'", file=sys.stderr)
        return REFUSED
    print(f"Parameter name: {d.name}\n  Type: {_TYPES[d.type][0]}\n  Description: {d.description}\n"
          f"  Constraints:\n    Read only: {str(d.read_only).lower()}\n"
          f"    Additional constraints: {d.additional_constraints}")
    return 0


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
    except SystemExit as e:  # argparse: --help is 0, a usage error 2
        return int(e.code or 0)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
