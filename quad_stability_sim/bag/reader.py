"""Reading rosbag2 MCAP bags (a bag directory with metadata.yaml, or a bare .mcap file).

    bag = BagReader("run1")                 # or "run1/run1_0.mcap"
    bag.topics                              # {name: TopicInfo(type, count, qos, hash, ...)}
    for m in bag.messages(topics=["/odom"]):
        m.topic, m.type, m.log_time_ns, m.data, m.msg   # raw CDR bytes and the decoded message

Bad input raises a BagError subclass with a one-line message: BagNotFoundError, EmptyBagError,
NotRos2BagError (not MCAP, or an MCAP of another profile or encoding), TruncatedBagError (no
footer: a recording cut off; BagReader(path, allow_truncated=True) reads the readable prefix,
`quad-stability-bag recover` makes a complete bag of it) and CorruptBagError (bad CRC, a chunk
that does not decompress, a malformed record). Messages of a type that cannot be imported are
reported (bag.unknown_types, a warning) and skipped when decoding; the rest is read.

Messages come in file order, which is log-time order for bags this project records (one
monotonic clock); pass log_time_order=True to sort (in memory) bags from elsewhere.
"""
import glob
import importlib
import io
import os
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import CRCValidationError, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4
ROS2_MESSAGE_ENCODING = "cdr"


class BagError(Exception):
    """A bag that cannot be read (or written); str() is one line saying why."""


class BagNotFoundError(BagError):
    pass


class EmptyBagError(BagError):
    pass


class NotRos2BagError(BagError):
    pass


class TruncatedBagError(BagError):
    pass


class CorruptBagError(BagError):
    pass


class UnknownTypeError(BagError):
    pass


_message_classes = {}


def get_message_class(type_name: str):
    """The Python class of 'pkg/msg/Type' (rosidl_runtime_py's get_message when installed, else an
    import of pkg.msg); UnknownTypeError if it cannot be imported."""
    if type_name in _message_classes:
        return _message_classes[type_name]
    from quad_stability_sim.bag.schema import SchemaError, split_type_name
    try:
        pkg, ns, name = split_type_name(type_name)
    except SchemaError as e:
        raise UnknownTypeError(str(e)) from None
    cls = None
    try:
        from rosidl_runtime_py.utilities import get_message  # not in the PyPI wheels
        cls = get_message(f"{pkg}/{ns}/{name}")
    except ImportError:
        pass
    except (AttributeError, ModuleNotFoundError, ValueError):
        raise UnknownTypeError(f"unknown message type {type_name}") from None
    if cls is None:
        try:
            cls = getattr(importlib.import_module(f"{pkg}.{ns}"), name)
        except (ImportError, AttributeError):
            raise UnknownTypeError(f"unknown message type {type_name} (no Python module {pkg}.{ns} "
                                   f"with {name})") from None
    _message_classes[type_name] = cls
    return cls


class BagMessage(NamedTuple):
    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes  # the CDR bytes as recorded
    msg: object  # the decoded message (None when decode=False)


@dataclass
class TopicInfo:
    name: str
    type: str
    count: int = 0
    message_encoding: str = ROS2_MESSAGE_ENCODING
    schema_encoding: str = "ros2msg"
    schema_text: str = ""
    offered_qos_profiles: list = field(default_factory=list)  # dicts with policy names (schema.parse_qos_yaml)
    offered_qos_yaml: str = ""
    type_hash: str = ""


@dataclass
class _FileInfo:
    path: str
    size: int
    library: str = ""
    complete: bool = False  # footer and magic at the end
    has_summary: bool = False
    data_start: int = 0
    data_end: int = 0  # where the data section ends (summary start, footer) or the file's end
    readable_end: int = 0  # end of the last complete record (truncated files)
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    channel_counts: dict = field(default_factory=dict)
    message_count: int = 0
    start_ns: Optional[int] = None
    end_ns: Optional[int] = None
    chunk_count: int = 0
    compression: set = field(default_factory=set)
    statistics: Optional[Statistics] = None
    metadata_records: dict = field(default_factory=dict)  # name -> {key: value}
    scanned_schemas: dict = field(default_factory=dict)  # as found by the last full pass
    scanned_channels: dict = field(default_factory=dict)
    scanned_chunks: int = 0


def _short(path: str) -> str:
    return os.path.relpath(path) if not os.path.relpath(path).startswith("../..") else path


_RECORD_TYPES = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk,
                 Opcode.METADATA: Metadata, Opcode.STATISTICS: Statistics, Opcode.CHUNK_INDEX: ChunkIndex,
                 Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer}


def _parse(opcode: int, body: bytes):
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    record_type = _RECORD_TYPES.get(opcode)
    return None if record_type is None else record_type.read(stream)  # None: indexes, attachments: not needed


class BagReader:
    """A bag directory or .mcap file, opened for reading; see the module docstring."""

    def __init__(self, path: str, allow_truncated: bool = False):
        self.path = os.path.abspath(os.fspath(path))
        self.allow_truncated = allow_truncated
        self.metadata_yaml = None  # metadata.yaml's rosbag2_bagfile_information, when there is one
        self.files = [self._open_file(p) for p in self._mcap_paths()]
        self.truncated = any(not f.complete for f in self.files)
        self.unknown_types = {}  # type -> reason
        self.topics = {}
        for f in self.files:
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                info = self.topics.get(ch.topic)
                if info is None:
                    from quad_stability_sim.bag.schema import parse_qos_yaml
                    qos_yaml = ch.metadata.get("offered_qos_profiles", "")
                    info = self.topics[ch.topic] = TopicInfo(
                        name=ch.topic, type=schema.name if schema else "", message_encoding=ch.message_encoding,
                        schema_encoding=schema.encoding if schema else "",
                        schema_text=schema.data.decode("utf-8", "replace") if schema else "",
                        offered_qos_profiles=parse_qos_yaml(qos_yaml), offered_qos_yaml=qos_yaml,
                        type_hash=ch.metadata.get("topic_type_hash", ""))
                info.count += f.channel_counts.get(cid, 0)
        for info in self.topics.values():
            if info.message_encoding != ROS2_MESSAGE_ENCODING:
                raise NotRos2BagError(f"{_short(self.path)}: not a ROS 2 bag: topic {info.name} has message "
                                      f"encoding {info.message_encoding!r}, expected 'cdr'")

    # -- summary numbers --
    @property
    def message_count(self) -> int:
        return sum(f.message_count for f in self.files)

    @property
    def start_ns(self) -> Optional[int]:
        starts = [f.start_ns for f in self.files if f.start_ns is not None]
        return min(starts) if starts else None

    @property
    def end_ns(self) -> Optional[int]:
        ends = [f.end_ns for f in self.files if f.end_ns is not None]
        return max(ends) if ends else None

    @property
    def duration_ns(self) -> int:
        return (self.end_ns - self.start_ns) if self.start_ns is not None else 0

    @property
    def size_bytes(self) -> int:
        return sum(f.size for f in self.files)

    @property
    def compression(self) -> str:
        kinds = sorted(set().union(*(f.compression for f in self.files)) if self.files else set())
        return ", ".join(k or "none" for k in kinds) or "none"

    @property
    def has_summary(self) -> bool:
        return all(f.has_summary for f in self.files)

    @property
    def ros_distro(self) -> str:
        """From metadata.yaml, else from the 'rosbag2' metadata record if a pass has read it."""
        if self.metadata_yaml and self.metadata_yaml.get("ros_distro"):
            return str(self.metadata_yaml["ros_distro"])
        for f in self.files:
            text = f.metadata_records.get("rosbag2", {}).get("serialized_metadata", "")
            for line in text.splitlines():
                if line.startswith("ros_distro:"):
                    return line.split(":", 1)[1].strip()
        return ""

    # -- opening --
    def _mcap_paths(self):
        if not os.path.exists(self.path):
            raise BagNotFoundError(f"{_short(self.path)}: no such file or directory")
        if os.path.isfile(self.path):
            return [self.path]
        meta_path = os.path.join(self.path, "metadata.yaml")
        names = None
        if os.path.isfile(meta_path):
            import yaml
            try:
                with open(meta_path, encoding="utf-8") as f:
                    doc = yaml.safe_load(f)
                self.metadata_yaml = doc["rosbag2_bagfile_information"]
                storage = self.metadata_yaml.get("storage_identifier", "mcap")
                if storage != "mcap":
                    raise NotRos2BagError(f"{_short(meta_path)}: storage {storage!r} is not supported (only mcap)")
                names = list(self.metadata_yaml.get("relative_file_paths") or [])
            except (yaml.YAMLError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as e:
                raise CorruptBagError(f"{_short(meta_path)}: not a rosbag2 metadata file "
                                      f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
        if names:
            paths = [os.path.join(self.path, n) for n in names]
            missing = [p for p in paths if not os.path.isfile(p)]
            if missing:
                raise BagNotFoundError(f"{_short(missing[0])}: listed in metadata.yaml but missing")
            return paths
        paths = sorted(glob.glob(os.path.join(self.path, "*.mcap")))
        if not paths:
            raise BagNotFoundError(f"{_short(self.path)}: a directory without .mcap files")
        return paths

    def _open_file(self, path) -> _FileInfo:
        size = os.path.getsize(path)
        info = _FileInfo(path=path, size=size)
        name = _short(path)
        if size == 0:
            raise EmptyBagError(f"{name}: empty file")
        with open(path, "rb") as f:
            if f.read(8) != MAGIC:
                raise NotRos2BagError(f"{name}: not an MCAP file (bad magic)")
            head = f.read(9)
            if len(head) < 9:
                raise TruncatedBagError(f"{name}: truncated inside the MCAP header")
            opcode, length = struct.unpack("<BQ", head)
            body = f.read(length) if length < size else b""
            if opcode != Opcode.HEADER or len(body) != length:
                raise CorruptBagError(f"{name}: the MCAP header record is missing or cut off")
            try:
                header = _parse(opcode, body)
            except Exception as e:
                raise CorruptBagError(f"{name}: malformed MCAP header ({type(e).__name__})") from None
            if header.profile != "ros2":
                raise NotRos2BagError(f"{name}: not a ROS 2 bag (MCAP profile {header.profile!r}, expected 'ros2')")
            info.library = header.library
            info.data_start = 8 + 9 + length
            footer = self._read_footer(f, size)
            if footer is not None:
                info.complete = True
                info.data_end = footer.summary_start or (size - 8 - FOOTER_RECORD_SIZE)
                if footer.summary_start:
                    self._read_summary(f, info, footer, size)
            else:
                if not self.allow_truncated:
                    raise TruncatedBagError(f"{name}: truncated (no MCAP footer: the recording was cut off); "
                                            f"'quad-stability-bag recover' rewrites its readable part into a complete bag")
                info.data_end = size
        if not info.has_summary:
            self._scan(info)
        return info

    @staticmethod
    def _read_footer(f, size):
        if size < 8 + 9 + 8 + FOOTER_RECORD_SIZE:
            return None
        f.seek(size - 8)
        if f.read(8) != MAGIC:
            return None
        f.seek(size - 8 - FOOTER_RECORD_SIZE)
        raw = f.read(FOOTER_RECORD_SIZE)
        opcode, length = struct.unpack("<BQ", raw[:9])
        if opcode != Opcode.FOOTER or length != 20:
            return None
        return _parse(opcode, raw[9:])

    def _read_summary(self, f, info: _FileInfo, footer: Footer, size: int):
        name = _short(info.path)
        footer_start = size - 8 - FOOTER_RECORD_SIZE
        if not info.data_start <= footer.summary_start <= footer_start:
            raise CorruptBagError(f"{name}: the footer points outside the file (corrupt footer)")
        f.seek(footer.summary_start)
        summary = f.read(footer_start - footer.summary_start)
        if footer.summary_crc:
            crc = zlib.crc32(summary)
            crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, footer.summary_start,
                                         footer.summary_offset_start), crc)
            if crc != footer.summary_crc:
                raise CorruptBagError(f"{name}: corrupt summary section (CRC mismatch: "
                                      f"expected {footer.summary_crc:#010x}, computed {crc:#010x})")
        channels, schemas = {}, {}
        for offset, opcode, body in self._records(io.BytesIO(summary), 0, len(summary), strict=True, name=name,
                                                  base=footer.summary_start):
            rec = self._parse_or_fail(opcode, body, name, offset)
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Statistics):
                info.statistics = rec
            elif isinstance(rec, ChunkIndex):
                info.compression.add(rec.compression)
        if info.statistics is None or (info.statistics.channel_count and not channels):
            return  # not enough in the summary: scan the data section
        info.schemas, info.channels = schemas, channels
        st = info.statistics
        info.channel_counts = dict(st.channel_message_counts)
        info.message_count = st.message_count
        info.chunk_count = st.chunk_count
        if st.message_count:
            info.start_ns, info.end_ns = st.message_start_time, st.message_end_time
        info.has_summary = True

    @staticmethod
    def _parse_or_fail(opcode, body, name, offset):
        try:
            return _parse(opcode, body)
        except Exception as e:
            raise CorruptBagError(f"{name}: malformed MCAP record (opcode {opcode:#04x}) at byte {offset} "
                                  f"({type(e).__name__})") from None

    @staticmethod
    def _records(f, start, end, strict, name, base=0):
        """(offset, opcode, body) of the records in [start, end). strict: a record that runs past
        `end` is corruption; otherwise (a truncated file) the records stop before it."""
        f.seek(start)
        offset = start
        while offset < end:
            head = f.read(9)
            if len(head) < 9 or offset + 9 > end:
                if strict:
                    raise CorruptBagError(f"{name}: malformed record at byte {base + offset} (cut off)")
                return
            opcode, length = struct.unpack("<BQ", head)
            if offset + 9 + length > end:
                if strict:
                    raise CorruptBagError(f"{name}: malformed record at byte {base + offset} (its length "
                                          f"{length} runs past the end of the section)")
                return
            body = f.read(length)
            yield base + offset, opcode, body
            offset += 9 + length

    def _chunk_records(self, chunk, name, offset):
        try:
            return breakup_chunk(chunk, validate_crc=True)
        except CRCValidationError as e:
            raise CorruptBagError(f"{name}: corrupt chunk at byte {offset} (CRC mismatch: expected "
                                  f"{e.expected:#010x}, computed {e.actual:#010x})") from None
        except Exception as e:
            raise CorruptBagError(f"{name}: corrupt chunk at byte {offset} (cannot be decompressed or parsed: "
                                  f"{type(e).__name__})") from None

    def _iter_file(self, info: _FileInfo):
        """(schemas, channels, Message) for every message in file order, schemas and channels as
        known at that point. Validates chunk CRCs."""
        name = _short(info.path)
        schemas, channels = {}, {}
        chunks = 0
        with open(info.path, "rb") as f:
            for offset, opcode, body in self._records(f, info.data_start, info.data_end, strict=info.complete,
                                                      name=name):
                if opcode not in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.METADATA):
                    info.readable_end = offset + 9 + len(body)
                    continue
                rec = self._parse_or_fail(opcode, body, name, offset)
                inner = self._chunk_records(rec, name, offset) if isinstance(rec, Chunk) else [rec]
                if isinstance(rec, Chunk):
                    info.compression.add(rec.compression)
                elif isinstance(rec, Metadata):
                    info.metadata_records[rec.name] = dict(rec.metadata)
                for r in inner:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        yield schemas, channels, r
                chunks += isinstance(rec, Chunk)
                info.readable_end = offset + 9 + len(body)
        info.scanned_schemas, info.scanned_channels, info.scanned_chunks = schemas, channels, chunks

    def _scan(self, info: _FileInfo):
        counts = {}
        for _, _, m in self._iter_file(info):
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            info.start_ns = m.log_time if info.start_ns is None else min(info.start_ns, m.log_time)
            info.end_ns = m.log_time if info.end_ns is None else max(info.end_ns, m.log_time)
        info.schemas, info.channels = dict(info.scanned_schemas), dict(info.scanned_channels)
        info.channel_counts = counts
        info.message_count = sum(counts.values())
        info.chunk_count = info.scanned_chunks

    # -- reading --
    def check(self):
        """Reads every record of every file (chunk CRCs checked); raises CorruptBagError."""
        for info in self.files:
            for _ in self._iter_file(info):
                pass

    def rosbag2_metadata(self) -> Optional[str]:
        """The 'rosbag2' metadata record's serialized_metadata text (of the first file that has one)."""
        for info in self.files:
            if not info.metadata_records:
                for _ in self._iter_file(info):
                    pass
            rec = info.metadata_records.get("rosbag2")
            if rec and "serialized_metadata" in rec:
                return rec["serialized_metadata"]
        return None

    def _message_class(self, type_name):
        if type_name in self.unknown_types:
            return None
        try:
            return get_message_class(type_name)
        except UnknownTypeError as e:
            self.unknown_types[type_name] = str(e)
            topics = sorted(t.name for t in self.topics.values() if t.type == type_name)
            warnings.warn(f"{_short(self.path)}: {e}: skipping {', '.join(topics)}", stacklevel=3)
            return None

    def messages(self, topics=None, decode=True, start_ns=None, end_ns=None, log_time_order=False):
        """BagMessage for each message (of `topics` if given, log time in [start_ns, end_ns)).
        decode=True: deserialize with rclpy; messages of unknown types are skipped (reported once)."""
        if log_time_order:
            yield from sorted(self.messages(topics, decode, start_ns, end_ns), key=lambda m: m.log_time_ns)
            return
        wanted = None if topics is None else set(topics)
        deserialize = None
        if decode:
            from rclpy.serialization import deserialize_message as deserialize
        for info in self.files:
            for schemas, channels, m in self._iter_file(info):
                ch = channels.get(m.channel_id) or info.channels.get(m.channel_id)
                if ch is None:
                    raise CorruptBagError(f"{_short(info.path)}: a message refers to channel {m.channel_id}, "
                                          f"which is not defined before it")
                if wanted is not None and ch.topic not in wanted:
                    continue
                if (start_ns is not None and m.log_time < start_ns) or (end_ns is not None and m.log_time >= end_ns):
                    continue
                schema = schemas.get(ch.schema_id) or info.schemas.get(ch.schema_id)
                type_name = schema.name if schema else ""
                msg = None
                if decode:
                    cls = self._message_class(type_name)
                    if cls is None:
                        continue
                    try:
                        msg = deserialize(m.data, cls)
                    except Exception as e:
                        raise CorruptBagError(f"{_short(info.path)}: a message on {ch.topic} cannot be deserialized "
                                              f"as {type_name} ({type(e).__name__})") from None
                yield BagMessage(ch.topic, type_name, m.log_time, m.publish_time, bytes(m.data), msg)

    def __iter__(self):
        return self.messages()

    def topic_counts(self) -> dict:
        return {name: t.count for name, t in sorted(self.topics.items())}
