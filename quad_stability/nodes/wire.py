"""CDR bytes of a fixed-shape message, its numbers written in place: for the 500 Hz publishers.

A 500 Hz publisher sends the same shape every tick (the same names, frame ids and sequence
lengths); only the stamp and the float64 numbers change. rclpy's publish of a message converts
it field by field into C and serialises it, and filling the message runs each field's Python
setter: 110-130 us of CPU a publish on a slow 2-core machine, where publishing the CDR bytes
took 60-80 us (2026-12-24, docs/speed.md). `FixedLayout` serialises the message once, in its
shape, and finds where each number lies in the bytes; a tick then writes the stamp and its
numbers there and publishes the bytes (rclpy's `Publisher.publish` takes bytes as they are).

A subscriber gets the same bytes rclpy would have sent: the recorder, the bag and every
reader see no difference.
"""
import struct

import numpy as np
from rclpy.serialization import serialize_message
from rosidl_parser.definition import AbstractSequence, AbstractString, AbstractWString, Array, BasicType

from builtin_interfaces.msg import Time as TimeMsg

_ENCAPSULATION = 4  # bytes before the CDR body; the body aligns float64 to 8 bytes from there
_STAMP = struct.Struct("<iI")  # header.stamp (sec, nanosec), the first field of a stamped message
_PROBE_STAMP = (0x5A17A5E1, 0x2B5E0D1)
# Probe numbers: distinct doubles near 1.5 and -2.7 (so that a fill which rotates or scales them
# changes them) whose bit patterns the rest of a message does not hold
_PROBE_BITS = (0x3FF8_A17A_5E00_0000, 0xC005_A17A_5E00_0000)
_BASIC_SIZES = {"boolean": 1, "octet": 1, "char": 1, "wchar": 2, "uint8": 1, "int8": 1, "uint16": 2, "int16": 2,
                "uint32": 4, "int32": 4, "uint64": 8, "int64": 8, "float": 4, "double": 8, "long double": 16}


def cdr_size(msg) -> int:
    """The exact length of msg's CDR bytes, encapsulation included, as a publish sends them
    (rclpy's serialize_message can return more: its buffer as estimated, 4 bytes over for a
    JointTrajectory, which strict readers such as rosbags reject)."""
    return _ENCAPSULATION + _end(msg, None, 0)


def _align(pos: int, n: int) -> int:
    return pos + (-pos) % min(n, 8)  # XCDR1: aligned to the size, at most 8, from the body's start


def _end(value, slot_type, pos: int) -> int:
    """Where `value` of rosidl type slot_type (None: a message) ends when it starts at pos."""
    if isinstance(slot_type, BasicType):
        n = _BASIC_SIZES[slot_type.typename]
        return _align(pos, n) + n
    if isinstance(slot_type, AbstractString):
        return _align(pos, 4) + 4 + len(value.encode()) + 1
    if isinstance(slot_type, AbstractWString):
        raise ValueError("cdr_size: wide strings are not supported")
    if isinstance(slot_type, (Array, AbstractSequence)):
        if isinstance(slot_type, AbstractSequence):
            pos = _align(pos, 4) + 4  # the length
        for item in value:
            pos = _end(item, slot_type.value_type, pos)
        return pos
    for name, item_type in zip(value.get_fields_and_field_types(), type(value).SLOT_TYPES):
        pos = _end(getattr(value, name), item_type, pos)
    return pos


class FixedLayout:
    """`fill(stamp, *arrays)` builds the message the typed way, with `arrays` of the given sizes
    copied into its float64 fields unchanged; `encode(ns, *arrays)` gives the CDR bytes that
    message would have, for a stamp of `ns` nanoseconds (sim time).

    Built by probing: `fill` is called with distinct numbers, the result serialised, and each
    number found in the bytes; twice, with other numbers, so that none lands by chance. A fill
    that changes a number (a conversion, a sum) or drops one cannot be probed: ValueError. So
    can a message whose header stamp is not its first field.
    """

    def __init__(self, fill, sizes):
        self.sizes = tuple(int(n) for n in sizes)
        layouts = [self._probe(fill, bits) for bits in _PROBE_BITS]  # two, so no number fits by chance
        if not np.array_equal(layouts[0][1], layouts[1][1]):
            raise ValueError("FixedLayout: the numbers do not land in the same place for other values")
        self.template, self.index = layouts[0]
        n_slots = (len(self.template) - _ENCAPSULATION) // 8
        self.slots = np.frombuffer(self.template, dtype="<f8", offset=_ENCAPSULATION, count=n_slots)
        self.values = np.empty(sum(self.sizes))

    def _probe(self, fill, first_bits):
        """(the message's CDR bytes, the float64 slot of each number) for numbers from first_bits."""
        total = sum(self.sizes)
        probe = (np.arange(total, dtype=np.uint64) + np.uint64(first_bits)).view(np.float64)
        split = np.split(probe, np.cumsum(self.sizes)[:-1]) if self.sizes else []
        msg = fill(TimeMsg(sec=_PROBE_STAMP[0], nanosec=_PROBE_STAMP[1]), *split)
        template = bytearray(serialize_message(msg)[:cdr_size(msg)])
        if _STAMP.unpack_from(template, _ENCAPSULATION) != _PROBE_STAMP:
            raise ValueError("FixedLayout: the message does not begin with its header stamp")
        n_slots = (len(template) - _ENCAPSULATION) // 8
        bits = np.frombuffer(template, dtype="<u8", offset=_ENCAPSULATION, count=n_slots)
        wanted = probe.view(np.uint64)
        slot = {int(b): i for i, b in enumerate(bits)}
        missing = [i for i, b in enumerate(wanted) if int(b) not in slot]
        if missing or np.count_nonzero(np.isin(bits, wanted)) != total:
            raise ValueError(f"FixedLayout: numbers {missing or '(some twice)'} are not copied unchanged, once, "
                             "into float64 fields of the message")
        return template, np.array([slot[int(b)] for b in wanted], dtype=np.intp)

    def encode(self, ns: int, *arrays) -> bytes:
        if len(arrays) != len(self.sizes):
            raise ValueError(f"FixedLayout.encode: {len(arrays)} arrays for {len(self.sizes)} fields")
        start = 0
        for a, n in zip(arrays, self.sizes):
            a = np.ravel(a)
            if a.size != n:
                raise ValueError(f"FixedLayout.encode: {a.size} numbers for a field of {n}")
            self.values[start:start + n] = a
            start += n
        self.slots[self.index] = self.values
        _STAMP.pack_into(self.template, _ENCAPSULATION, ns // 1_000_000_000, ns % 1_000_000_000)
        return bytes(self.template)
