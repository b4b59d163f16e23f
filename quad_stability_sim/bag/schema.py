"""What rosbag2 (Jazzy, rosbag2_storage_mcap) stores beside the messages, computed the same way:

- ros2msg schema text: the type's .msg file, then each dependency once (depth-first, in
  sorted order per file), each after a line of 80 '=' and 'MSG: pkg/Type' (DESIGN.md 6);
- the RIHS01 type hash, read from <prefix>/share/<pkg>/msg/<Type>.json;
- the QoS profiles YAML of a channel's `offered_qos_profiles` (metadata version 9 style:
  policies as lower-case names, durations as {sec, nsec}).

No ROS import here: the .msg and .json files are found through AMENT_PREFIX_PATH (set to
sys.prefix when unset: the PyPI wheels do not set it).
"""
import json
import os
import re
import sys

SEPARATOR = "=" * 80 + "\n"
# rosbag2_storage_mcap's regexes (message_definition_cache.cpp), as Python patterns
_PACKAGE_TYPENAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
PRIMITIVE_TYPES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                             "int32", "uint32", "int64", "uint64", "string", "wstring"})

RMW_DURATION_INFINITE_NS = 2**63 - 1  # {sec: 9223372036, nsec: 854775807}


class SchemaError(LookupError):
    """A type whose definition cannot be found; the text says which and where it was looked for."""


def ensure_ament_prefix_path() -> str:
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return os.environ["AMENT_PREFIX_PATH"]


def split_type_name(type_name: str):
    """'sensor_msgs/msg/JointState' or 'sensor_msgs/JointState' -> ('sensor_msgs', 'msg', 'JointState')."""
    m = _PACKAGE_TYPENAME.match(type_name)
    if not m:
        raise SchemaError(f"type name {type_name!r} is not of the form pkg/msg/Type")
    return m.group(1), (m.group(2) or "msg/").rstrip("/"), m.group(3)


def normalize_type_name(type_name: str) -> str:
    pkg, ns, name = split_type_name(type_name)
    return f"{pkg}/{ns}/{name}"


def _share_dirs(pkg: str):
    for prefix in ensure_ament_prefix_path().split(os.pathsep):
        if prefix:
            yield os.path.join(prefix, "share", pkg)


def interface_file(type_name: str, extension: str) -> str:
    """Path of <prefix>/share/<pkg>/<msg|srv>/<Type><extension> for the first prefix that has it."""
    pkg, ns, name = split_type_name(type_name)
    tried = []
    for share in _share_dirs(pkg):
        path = os.path.join(share, ns, name + extension)
        if os.path.isfile(path):
            return path
        tried.append(path)
    raise SchemaError(f"no {extension} file for {type_name} (looked for {', '.join(tried) or 'nothing: AMENT_PREFIX_PATH is empty'})")


def msg_dependencies(text: str, package: str):
    """The non-primitive field types of a .msg text as 'pkg/Type', sorted (rosbag2's std::set)."""
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


_definition_cache = {}


def _msg_text(type_name: str) -> str:
    if type_name not in _definition_cache:
        with open(interface_file(type_name, ".msg"), encoding="utf-8") as f:
            _definition_cache[type_name] = f.read()
    return _definition_cache[type_name]


def ros2msg_schema(type_name: str) -> str:
    """The schema text rosbag2 writes for `type_name` (encoding 'ros2msg')."""
    seen = set()

    def append(name, depth):
        if depth <= 0:
            raise SchemaError(f"reached max recursion depth resolving the definition of {type_name}")
        text = _msg_text(name)
        out = text
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + SEPARATOR + "MSG: " + dep + "\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


def type_hash(type_name: str) -> str:
    """RIHS01_... from the type's .json type description; '' if the file has none."""
    full = normalize_type_name(type_name)
    try:
        path = interface_file(full, ".json")
    except SchemaError:
        return ""
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry.get("hash_string", "")
    return ""


# -- QoS --------------------------------------------------------------------------------------------

_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"}
POLICY_NAMES = {"history": _HISTORY, "reliability": _RELIABILITY, "durability": _DURABILITY, "liveliness": _LIVELINESS}


def _duration(ns: int) -> dict:
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_dict(profile) -> dict:
    """An rclpy QoSProfile as rosbag2 (metadata version 9) writes one."""
    def name(kind, value):
        return POLICY_NAMES[kind].get(int(value), "unknown")

    def dur(d):
        return _duration(d.nanoseconds)

    return {"history": name("history", profile.history), "depth": int(profile.depth),
            "reliability": name("reliability", profile.reliability),
            "durability": name("durability", profile.durability),
            "deadline": dur(profile.deadline), "lifespan": dur(profile.lifespan),
            "liveliness": name("liveliness", profile.liveliness),
            "liveliness_lease_duration": dur(profile.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions)}


def qos_yaml(profiles) -> str:
    """The `offered_qos_profiles` channel metadata: yaml-cpp's block dump of the list of profiles
    (rclpy QoSProfiles or qos_dict() dicts)."""
    items = [p if isinstance(p, dict) else qos_dict(p) for p in profiles]
    if not items:
        return "[]"
    return dump_yaml(items).rstrip("\n")


def parse_qos_yaml(text):
    """The profiles (list of dicts with policy names) from an offered_qos_profiles value: a YAML
    string (channel metadata, metadata.yaml before v9) or a list (metadata.yaml v9). Integer
    policies (versions <= 8) become names. Unparseable text gives []."""
    if isinstance(text, str):
        if not text.strip():
            return []
        import yaml
        try:
            items = yaml.safe_load(text)
        except yaml.YAMLError:
            return []
    else:
        items = text
    out = []
    for item in items or []:
        if not isinstance(item, dict):
            continue
        p = dict(item)
        for kind, names in POLICY_NAMES.items():
            if isinstance(p.get(kind), int):
                p[kind] = names.get(p[kind], "unknown")
        out.append(p)
    return out


# -- a small YAML emitter in yaml-cpp's style (block, 2-space indent, sequences indented) ----------

_PLAIN = re.compile(r"^[A-Za-z_/][A-Za-z0-9_/.\-]*$")
_RESERVED = {"true", "false", "yes", "no", "on", "off", "null", "y", "n", "~"}


def _scalar(v) -> str:
    if v is None:
        return "~"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    s = str(v)
    if s and _PLAIN.match(s) and s.lower() not in _RESERVED:
        return s
    return json.dumps(s)


def dump_yaml(value, indent=0) -> str:
    """Block YAML for dicts, lists and scalars; empty collections as {} / []."""
    pad = " " * indent
    if isinstance(value, dict):
        if not value:
            return pad + "{}\n"
        out = ""
        for k, v in value.items():
            if isinstance(v, dict) and v:
                out += f"{pad}{k}:\n" + dump_yaml(v, indent + 2)
            elif isinstance(v, list) and v:
                out += f"{pad}{k}:\n" + dump_yaml(v, indent + 2)
            else:
                out += f"{pad}{k}: {_inline(v)}\n"
        return out
    if isinstance(value, list):
        if not value:
            return pad + "[]\n"
        out = ""
        for item in value:
            if isinstance(item, (dict, list)) and item:
                body = dump_yaml(item, indent + 2)
                out += pad + "- " + body[indent + 2:]
            else:
                out += f"{pad}- {_inline(item)}\n"
        return out
    return pad + _scalar(value) + "\n"


def _inline(v) -> str:
    if isinstance(v, dict):
        return "{}"
    if isinstance(v, list):
        return "[]"
    return _scalar(v)
