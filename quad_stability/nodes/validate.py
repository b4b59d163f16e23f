"""What every node does with a message it cannot use: the checks' bounds, the stamp gate, the counts.

conversions.py checks each message's content as it turns it into arrays (names, lengths,
finite values, the bounds below) and raises MalformedMessage with a kind and a one-line
reason; InputGuard adds the stamp checks, counts each rejection per topic and kind, logs
it (at most once a second per topic) and gives the counts for /diagnostics. A rejected
message is dropped: the node goes on with its other inputs (the docs' "Bad input" page).
"""
import collections
import math
import time

import numpy as np

# Beyond these a value is no reading of this robot (a 12 kg quadruped, 0.6 m/s at most)
# but a broken sensor, a unit error or an overflow. The limits are far outside what a fall does.
MAX_JOINT_ANGLE_RAD = 2.0 * math.pi  # a full turn: every joint's URDF range is less than 3 rad
MAX_JOINT_RATE_RAD_S = 100.0  # the URDF's joint velocity limits are 20-30 rad/s
MAX_JOINT_TORQUE_NM = 1000.0  # effort of /joint_states, tau_ff: the URDF's limits are 18-26 N m
MAX_JOINT_KP = 1e4  # N m/rad (Table 2: at most 100); params.py allows 1000
MAX_JOINT_KD = 1e3  # N m s/rad (Table 2: at most 12); params.py allows 100
MAX_POSITION_M = 1e4  # |x|, |y|, |z| of the base or a foot in odom
MAX_LINEAR_VELOCITY_M_S = 20.0  # of the base (commanded at most 2), of a swing foot
MAX_ANGULAR_VELOCITY_RAD_S = 50.0  # of the base (gyro, odom)
MAX_SPECIFIC_FORCE_M_S2 = 1000.0  # the IMU's accelerometer: 100 g
MAX_YAW_RAD = 1e6  # the plan's heading is not wrapped
MAX_GAIT_PERIOD_S = 60.0
MAX_QUAT_NORM_ERROR = 0.1  # a quaternion's norm within 1 +- this is normalised, else rejected
MAX_CMD_LINEAR_M_S = 10.0  # /cmd_vel: up to the planner's limits it is taken, beyond clamped,
MAX_CMD_ANGULAR_RAD_S = 20.0  # beyond these dropped (no joystick sends them)
MAX_PUSH_FORCE_N = 1000.0  # /sim/push: 100 N s in the default 0.1 s; the robot survives about 12

# Stamps: a message more than this ahead of the newest stamp the node accepted is rejected
# (in lockstep the simulator's ticks arrive in order and the gait state one tick ahead;
# a node taking only the newest sample in real time may skip a few) ...
LOCKSTEP_LEAD_TICKS = 3
REALTIME_LEAD_S = 0.1
# ... unless this many in a row of one topic were, each newer than the one before: then the
# stream itself has moved on (the node was stopped for a while) and is taken again.
RESYNC_AFTER = 3

LOG_PERIOD_S = 1.0  # wall time between two log lines of one topic's rejections

KINDS = ("names", "length", "not_finite", "implausible", "stamp_past", "stamp_future", "malformed")


# a stamp read from a message's bytes (common.header_stamp): what InputGuard.take reads of a stamp
Stamp = collections.namedtuple("Stamp", "sec nanosec")


class MalformedMessage(ValueError):
    """A message that cannot be used; `kind` (one of KINDS) says what was wrong, the text why."""

    def __init__(self, text: str, kind: str = "malformed"):
        super().__init__(text)
        self.kind = kind


def check_values(what: str, a: np.ndarray, bound) -> np.ndarray:
    """a itself if every |value| <= bound (a float, or an array like a); else MalformedMessage."""
    # False for NaN as well: two numpy calls in the common case (the 500 Hz inputs)
    if (np.abs(a).max() <= bound) if isinstance(bound, float) else (np.abs(a) <= bound).all():
        return a
    if not np.all(np.isfinite(a)):
        raise MalformedMessage(f"{what} is not finite", "not_finite")
    worst = np.unravel_index(np.argmax(np.abs(a) - bound), np.shape(a))
    raise MalformedMessage(f"{what} {float(np.asarray(a)[worst]):.6g} is beyond the plausible "
                           f"{float(np.broadcast_to(bound, np.shape(a))[worst]):g}", "implausible")


def lead_ns(p: dict) -> int:
    """How far ahead of the node's newest accepted stamp an input may be (see LOCKSTEP_LEAD_TICKS)."""
    if p.get("newest_inputs"):
        return round(REALTIME_LEAD_S * 1e9)
    return round(LOCKSTEP_LEAD_TICKS * 1e9 / p["control_rate_hz"])


class StampGate:
    """Stamps against the node's clock: the newest stamp it accepted (sim time: what its clock
    is set from). A stamp that is no time (negative, nanosec past 1 s) or more than `lead_ns`
    ahead is rejected, except the one after RESYNC_AFTER such rejections in a row on one topic."""

    def __init__(self, lead_ns: int):
        self.lead_ns = lead_ns
        self.newest_ns = None
        self.ahead = {}  # topic -> (rejections in a row for a future stamp, the last such stamp)

    def check(self, name: str, sec: int, nanosec: int) -> int:
        if sec < 0 or not 0 <= nanosec < 1_000_000_000:
            raise MalformedMessage(f"stamp {sec} s {nanosec} ns is no time", "malformed")
        ns = sec * 1_000_000_000 + nanosec
        if self.newest_ns is not None and ns > self.newest_ns + self.lead_ns:
            count, last = self.ahead.get(name, (0, -1))
            count = count + 1 if ns > last else 1
            if count <= RESYNC_AFTER:
                self.ahead[name] = (count, ns)
                raise MalformedMessage(f"stamp {ns * 1e-9:.6f} s is {(ns - self.newest_ns) * 1e-9:.6g} s ahead of "
                                       f"the node's clock (at most {self.lead_ns * 1e-9:g})", "stamp_future")
        self.ahead.pop(name, None)
        return ns

    def accept(self, ns: int) -> None:
        if self.newest_ns is None or ns > self.newest_ns:
            self.newest_ns = ns


class InputGuard:
    """A node's inputs through the checks: `take(name, stamp, parse, msg)` returns (ns, item) for
    a message that passed, (ns, None) for one whose stamp passed but whose content did not, and
    None for one whose stamp did not; each rejection counted and said. `topics` maps the node's
    input names to their topics; `older(name, ns)` says why a stamp can no longer be used ('' if
    it can: what is older than the last one used depends on how the node matches its inputs);
    `newer(name, ns)`, why it is of a time that has not come (a node that knows exactly: the
    simulator), on top of the gate's lead."""

    def __init__(self, node, topics: dict, lead_ns: int, older=lambda name, ns: "", newer=lambda name, ns: ""):
        self.logger = node.get_logger()
        self.topics = dict(topics)
        self.gate = StampGate(lead_ns)
        self.older, self.newer = older, newer
        self.counts = {name: collections.Counter() for name in self.topics}
        self.last_reason = dict.fromkeys(self.topics, "")
        self.last_log = {}  # name -> (wall time of the last line, rejections since)

    @property
    def total(self) -> int:
        return sum(sum(c.values()) for c in self.counts.values())

    def rejected(self, name: str, kind: str = None) -> int:
        counts = self.counts[name]
        return sum(counts.values()) if kind is None else counts[kind]

    def take(self, name, stamp, parse, msg, span_ns=0):
        """span_ns: how far past its stamp a message holds data (a /gait/state message's ticks): it
        is too old only if its last data is."""
        try:
            ns = self.gate.check(name, stamp.sec, stamp.nanosec)
            why = self.older(name, ns + span_ns)
            if why:
                raise MalformedMessage(f"stamp {ns * 1e-9:.6f} s is older than {why}", "stamp_past")
            why = self.newer(name, ns)
            if why:
                raise MalformedMessage(f"stamp {ns * 1e-9:.6f} s is {why}", "stamp_future")
        except MalformedMessage as e:
            self.reject(name, e)
            return None
        try:
            item = parse(msg)
        except MalformedMessage as e:
            self.reject(name, e)
            return ns, None
        self.gate.accept(ns)
        return ns, item

    def reject(self, name: str, error: MalformedMessage) -> None:
        self.counts[name][error.kind] += 1
        self.last_reason[name] = f"{error.kind}: {error}"
        now = time.monotonic()
        last, since = self.last_log.get(name, (None, 0))
        if last is not None and now - last < LOG_PERIOD_S:
            self.last_log[name] = (last, since + 1)
            return
        more = f" ({since} more since the last line)" if since else ""
        self.logger.warn(f"/{self.topics[name]} rejected: {self.last_reason[name]}{more}")
        self.last_log[name] = (now, 0)

    def diagnostic_values(self) -> dict:
        """rejected_<topic> (how many), rejected_<topic>_kinds ("kind: n, ..."), rejected_<topic>_last
        (the last one's kind and reason) for each input, and rejected_inputs (all of them)."""
        values = {"rejected_inputs": self.total}
        for name, topic in self.topics.items():
            key = "rejected_" + topic.strip("/").replace("/", "_")
            counts = self.counts[name]
            values[key] = sum(counts.values())
            values[key + "_kinds"] = ", ".join(f"{k}: {counts[k]}" for k in KINDS if counts[k])
            values[key + "_last"] = self.last_reason[name]
        return values
