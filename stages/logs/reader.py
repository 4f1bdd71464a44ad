"""Reading raw MCAP logs fast and suspiciously.

A linear scan of the file's top-level records (so a truncated file still yields every complete
chunk before the cut), each chunk's CRC checked, its messages grouped per topic, and the
fixed-layout CDR payloads decoded in bulk with numpy (one reshape per topic instead of a Python
call per field). Topics whose payloads vary in length, or whose schema has no fast layout, fall
back to mcap-ros2-support's generic decoder, which is also the reference the fast path is tested
against.

Problems never pass silently: each is a :class:`LogError` naming the file, the topic, the time
and what was expected. Problems confined to a time span (a corrupt chunk) are returned as
``damaged`` spans so that a caller can drop only the trials they touch.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END, OP_FOOTER = (
    0x03, 0x04, 0x05, 0x06, 0x0C, 0x0F, 0x02)


class LogError(Exception):
    """A problem in a raw log; the message says where and what was expected."""

    named_error = True  # the engine shows the message, not a traceback (pipeline/child.py)

    def __init__(self, file: str | Path, what: str, *, topic: str | None = None,
                 trial: int | None = None, time_ns: int | None = None):
        self.file, self.topic, self.trial, self.time_ns, self.what = (
            str(file), topic, trial, time_ns, what)
        where = [f"{self.file}"]
        if topic:
            where.append(f"topic {topic}")
        if trial is not None:
            where.append(f"trial {trial}")
        if time_ns is not None:
            where.append(f"t={time_ns / 1e9:.3f} s")
        super().__init__(", ".join(where) + f": {what}")


@dataclass
class TopicData:
    topic: str
    schema: str
    log_time: np.ndarray            # (n,) int64 ns
    payloads: list[bytes]           # raw CDR, in file order


@dataclass
class McapScan:
    path: Path
    topics: dict[str, TopicData]
    metadata: dict[str, dict[str, str]]
    schemas: dict[str, str]         # schema name -> ros2msg text
    truncated_at_ns: int | None = None      # log time of the last message before a cut
    damaged: list[tuple[int, int, str]] = field(default_factory=list)  # (start, end, why)
    all_topics: dict[str, str] = field(default_factory=dict)  # every channel: topic -> schema
    truncated_offset: int | None = None     # byte offset of the cut (or of the missing footer)

    def cut(self) -> str | None:
        """Where the file is cut short, or None when it ends in a footer."""
        if self.truncated_at_ns is None:
            return None
        after = (f"after the message at t={self.truncated_at_ns / 1e9:.3f} s"
                 if self.truncated_at_ns else "before any message")
        return (f"file truncated at byte {self.truncated_offset} ({after}; expected a complete "
                f"MCAP ending in a footer)")

    def damage(self) -> str | None:
        """What is wrong with the file as a whole (a cut, corrupt chunks), or None."""
        parts = [self.cut()] if self.cut() else []
        for t0, t1, why in self.damaged:
            parts.append(f"{why} between t={t0 / 1e9:.3f} and {t1 / 1e9:.3f} s")
        return "; ".join(parts) or None


def _string(buf: memoryview, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, off)
    return bytes(buf[off + 4: off + 4 + n]).decode(), off + 4 + n


def _map(buf: memoryview, off: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, off)
    end = off + 4 + n
    off += 4
    out = {}
    while off < end:
        k, off = _string(buf, off)
        v, off = _string(buf, off)
        out[k] = v
    return out, end


def scan_mcap(path: str | Path, topics: set[str] | None = None) -> McapScan:
    """Read every message of ``topics`` (all when None) with CRC checks, tolerating a cut."""
    return _Scanner(Path(path), topics).scan()


_MSG_HEAD = struct.Struct("<BQHIQ").unpack_from  # opcode, length, channel, sequence, time


class _Scanner:
    """One pass over an MCAP file's records: schemas, channels, metadata, the chunks (each
    CRC-checked and decompressed) and the messages of the wanted topics, filed by channel."""

    def __init__(self, path: Path, topics: set[str] | None):
        self.path, self.topics = path, topics
        self.schemas_by_id: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, tuple[str, int]] = {}
        self.per_topic: dict[str, tuple[list[int], list[bytes]]] = {}
        self.per_cid: dict[int, tuple[list[int], list[bytes]] | None] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.damaged: list[tuple[int, int, str]] = []
        self.last_time: int | None = None
        self.dctx = None

    def scan(self) -> McapScan:
        import zstandard

        self.dctx = zstandard.ZstdDecompressor()
        data = memoryview(self.path.read_bytes())
        if bytes(data[:8]) != MAGIC:
            raise LogError(self.path, "not an MCAP file (bad magic bytes)")
        footer, cut_at = self._records(data)
        if not footer:  # cut inside a record, or cleanly between two: either way incomplete
            truncated_at = self.last_time if self.last_time is not None else 0
            truncated_offset: int | None = cut_at if cut_at is not None else len(data)
        else:
            truncated_at, truncated_offset = None, None
        return self._result(truncated_at, truncated_offset)

    def _records(self, data: memoryview) -> tuple[bool, int | None]:
        """Walk the top-level records; (a footer was found, where the file is cut)."""
        off, end = 8, len(data)
        while off < end:
            if off + 9 > end:
                return False, off
            op, ln = struct.unpack_from("<BQ", data, off)
            body = off + 9
            if body + ln > end:
                return False, off
            try:
                if self._top_record(op, data, body, ln):
                    return True, None
            except (struct.error, UnicodeDecodeError, IndexError, ValueError,
                    OverflowError) as e:
                raise LogError(self.path, f"malformed MCAP record (opcode 0x{op:02x}) at byte "
                                          f"{off}: {e} (expected a valid MCAP file)") from None
            off = body + ln  # past DataEnd come the summary's schemas and channels: read them
        return False, None

    def _top_record(self, op: int, data: memoryview, body: int, ln: int) -> bool:
        """One top-level record; True at the footer."""
        if op == OP_CHUNK:
            self._chunk(data, body)
        elif op == OP_MESSAGE:  # an unchunked file
            self._messages(data, body - 9, body + ln)
        elif op in (OP_SCHEMA, OP_CHANNEL):
            self._record(op, data, body)
        elif op == OP_METADATA:
            name, o = _string(data, body)
            meta, _o = _map(data, o)
            self.metadata[name] = meta
        elif op == OP_FOOTER:
            return True
        return False

    def _chunk(self, data: memoryview, body: int) -> None:
        import zstandard

        t0, t1, usize, ucrc = struct.unpack_from("<QQQI", data, body)
        comp, o = _string(data, body + 28)
        (clen,) = struct.unpack_from("<Q", data, o)
        raw = data[o + 8: o + 8 + clen]
        try:
            if comp == "zstd":
                chunk = self.dctx.decompress(raw, max_output_size=usize)
            elif comp == "":
                chunk = bytes(raw)
            else:
                raise LogError(self.path, f"chunk compression {comp!r} is not supported "
                                          f"(expected zstd or none)", time_ns=t0)
            if ucrc and zlib.crc32(chunk) != ucrc:
                raise ValueError("CRC mismatch")
        except (zstandard.ZstdError, ValueError) as e:
            self.damaged.append((t0, t1, f"corrupt chunk ({e})"))
        else:
            self._messages(memoryview(chunk), 0, len(chunk))

    def _messages(self, buf: memoryview, start: int, stop: int) -> None:
        """The hot loop: one unpack per record, messages filed by channel id."""
        per_cid, msg_head = self.per_cid, _MSG_HEAD
        o = start
        last = self.last_time
        while o + 23 <= stop:
            op, ln, cid, _seq, log_time = msg_head(buf, o)
            body = o + 9
            if op == OP_MESSAGE:
                slot = per_cid.get(cid, False)
                if slot is False:
                    slot = self._slot(cid, log_time)
                if slot is not None:
                    slot[0].append(log_time)
                    slot[1].append(bytes(buf[body + 22: body + ln]))
                last = log_time
            elif op == OP_SCHEMA or op == OP_CHANNEL:
                self._record(op, buf, body)
            o = body + ln
        while o < stop:  # a short trailing record (never a message)
            op, ln = struct.unpack_from("<BQ", buf, o)
            if op == OP_SCHEMA or op == OP_CHANNEL:
                self._record(op, buf, o + 9)
            o += 9 + ln
        self.last_time = last

    def _slot(self, cid: int, log_time: int) -> tuple[list[int], list[bytes]] | None:
        """Where channel ``cid``'s messages go (None: a topic not wanted), decided once."""
        ch = self.channels.get(cid)
        if ch is None:
            raise LogError(self.path, f"message on channel {cid} that was never declared",
                           time_ns=log_time)
        slot = (self.per_topic.setdefault(ch[0], ([], []))
                if self.topics is None or ch[0] in self.topics else None)
        self.per_cid[cid] = slot
        return slot

    def _record(self, op: int, buf: memoryview, body: int) -> None:
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", buf, body)
            name, o = _string(buf, body + 2)
            _enc, o = _string(buf, o)
            (n,) = struct.unpack_from("<I", buf, o)
            self.schemas_by_id[sid] = (name, bytes(buf[o + 4: o + 4 + n]).decode())
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, body)
            topic, _o = _string(buf, body + 4)
            self.channels[cid] = (topic, sid)

    def _result(self, truncated_at: int | None, truncated_offset: int | None) -> McapScan:
        by_topic: dict[str, TopicData] = {}
        all_topics = {}
        for topic, sid in self.channels.values():
            name = self.schemas_by_id.get(sid, ("", ""))[0]
            all_topics[topic] = name
            if self.topics is not None and topic not in self.topics:
                continue
            times, payloads = self.per_topic.get(topic, ([], []))
            by_topic[topic] = TopicData(topic, name, np.array(times, dtype=np.int64), payloads)
        return McapScan(self.path, by_topic, self.metadata,
                        {name: text for name, text in self.schemas_by_id.values()},
                        truncated_at, self.damaged, all_topics, truncated_offset)


# -- fast fixed-layout decoders ----------------------------------------------------------------


def _fixed(payloads: list[bytes]) -> np.ndarray | None:
    """(n, L) uint8 view of equal-length payloads, or None if their lengths differ."""
    if not payloads:
        return np.zeros((0, 0), np.uint8)
    n0 = len(payloads[0])
    if any(len(p) != n0 for p in payloads):
        return None
    return np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(payloads), n0)


def _header_end(row: bytes) -> int:
    """Offset (in the payload, encapsulation included) just after a std_msgs/Header."""
    (n,) = struct.unpack_from("<I", row, 12)
    return 16 + n


def _aligned(off: int, n: int) -> int:
    return off + ((-(off - 4)) % n)


def _field(block: np.ndarray, off: int, dtype: str, count: int) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    raw = np.ascontiguousarray(block[:, off: off + size * count])
    return raw.view(dtype).reshape(len(block), count)


def _stamps(block: np.ndarray) -> np.ndarray:
    sec = _field(block, 4, "<i4", 1)[:, 0].astype(np.int64)
    nsec = _field(block, 8, "<u4", 1)[:, 0].astype(np.int64)
    return sec * 1_000_000_000 + nsec


#: The fixed CDR layouts the fast path decodes: after the std_msgs/Header, each field in order,
#: aligned to its element size as CDR aligns it. (name, dtype, count): count 1 is a column (n,),
#: more an (n, count) block; dtype "bool" is a byte read as a flag.
LAYOUTS: dict[str, tuple[tuple[str, str, int], ...]] = {
    "mfm_msgs/msg/BioTac": (("pdc", "<i2", 1), ("tdc", "<i2", 1), ("tac", "<i2", 1),
                            ("pac", "<i2", 22), ("electrodes", "<i2", 19)),
    "geometry_msgs/msg/WrenchStamped": (("wrench", "<f8", 6),),    # fx fy fz tx ty tz
    "mfm_msgs/msg/TensionControl": (
        ("phase", "u1", 1), ("active", "bool", 1), ("force", "<f8", 3),
        ("force_reference", "<f8", 3), ("force_magnitude_reference", "<f8", 1),
        ("velocity_reference", "<f8", 3), ("u", "<f8", 3), ("u_f", "<f8", 1),
        ("command_velocity", "<f8", 3), ("inverse_condition_number", "<f8", 1),
        ("grasp_position", "<f8", 3)),
    "geometry_msgs/msg/PoseStamped": (("position", "<f8", 3), ("orientation", "<f8", 4)),
}


def decode_fixed(schema: str, payloads: list[bytes]) -> dict[str, np.ndarray] | None:
    """The messages of a schema in ``LAYOUTS`` in bulk: ``stamp`` (the header's, int64 ns) and
    each field as one array over the messages; None when the payloads differ in length (a
    layout that is not fixed after all: the caller falls back to ``decode_generic``), or when
    their headers' frame ids differ in length (equal payload lengths can hide that in the
    alignment padding, which would shift every field)."""
    fields = LAYOUTS[schema]
    block = _fixed(payloads)
    if block is None:
        return None
    if len(block) and len(np.unique(_field(block, 12, "<u4", 1))) > 1:
        return None  # equal lengths, but frame ids of different lengths: the padding differs
    out = {"stamp": _stamps(block) if len(block) else np.zeros(0, np.int64)}
    off = _header_end(payloads[0]) if len(block) else 0
    for name, dtype, count in fields:
        raw = "u1" if dtype == "bool" else dtype
        shape = (0, count) if count > 1 else (0,)
        if not len(block):
            out[name] = np.zeros(shape, bool if dtype == "bool" else raw)
            continue
        off = _aligned(off, np.dtype(raw).itemsize)
        v = _field(block, off, raw, count)
        off += np.dtype(raw).itemsize * count
        v = v if count > 1 else v[:, 0].copy()
        out[name] = v != 0 if dtype == "bool" else v
    return out


def _fast_decoder(schema: str):
    def decode(payloads: list[bytes]) -> dict[str, np.ndarray] | None:
        return decode_fixed(schema, payloads)

    decode.__doc__ = f"{schema} in bulk (``decode_fixed``)"
    return decode


#: schema name -> its bulk decoder
FAST = {schema: _fast_decoder(schema) for schema in LAYOUTS}
decode_biotac = FAST["mfm_msgs/msg/BioTac"]
decode_wrench = FAST["geometry_msgs/msg/WrenchStamped"]
decode_tension_control = FAST["mfm_msgs/msg/TensionControl"]
decode_pose = FAST["geometry_msgs/msg/PoseStamped"]


def decode_generic(schema_name: str, schema_text: str, payloads: list[bytes]) -> list[object]:
    """mcap-ros2-support's decoder, message by message (the reference and the fallback), through
    its public DecoderFactory."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    decoder = DecoderFactory().decoder_for(
        "cdr", Schema(id=1, name=schema_name, encoding="ros2msg", data=schema_text.encode()))
    return [decoder(p) for p in payloads]
