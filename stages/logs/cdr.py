"""Fast CDR (little-endian XCDR1, as ROS 2 uses) encoders for the fixed message layouts.

mcap-ros2-support encodes any message from its schema but pays a Python call per field; the
recording stages write about a million messages per session, so these encoders pack each layout
with a few ``struct`` calls. They are tested byte for byte against mcap-ros2-support's decoder
(the independent reference). Alignment is relative to the byte after the 4-byte encapsulation
header; primitives align to their size (8 at most).

The ``*_many`` encoders make the messages of one stream at once (a trial's BioTac frames, its
wrench readings): the layout is the same in every message of a stream (the same frame id, the
same joint names), so ``CdrColumns`` lays it out once and fills each field for all messages in
one numpy assignment, byte for byte what the one-message encoders write (tested against them and
against mcap-ros2-support).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE


class CdrWriter:
    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def pack(self, fmt: str, align: int, *values: object) -> None:
        self.align(align)
        self.buf += struct.pack("<" + fmt, *values)

    def string(self, s: str) -> None:
        data = s.encode()
        self.pack("I", 4, len(data) + 1)
        self.buf += data + b"\x00"

    def header(self, stamp_ns: int, frame_id: str) -> None:
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        self.pack("iI", 4, sec, nsec)
        self.string(frame_id)

    def f64_seq(self, values: Sequence[float]) -> None:
        self.pack("I", 4, len(values))
        if values:
            self.pack(f"{len(values)}d", 8, *values)

    def bytes(self) -> bytes:
        return bytes(self.buf)


class CdrColumns:
    """``CdrWriter``'s layout for ``n`` messages at once: every field is either a column (one
    value, or one row of values, per message) or the same bytes in all of them, so strings and
    sequence lengths must not vary between the messages."""

    __slots__ = ("n", "size", "fields")

    def __init__(self, n: int) -> None:
        self.n, self.size = n, 0
        self.fields: list[tuple[int, np.ndarray]] = []
        self.const(ENCAPSULATION)

    def align(self, n: int) -> None:
        self.size += (-(self.size - 4)) % n

    def const(self, data: bytes) -> None:
        self.fields.append((self.size, np.frombuffer(data, np.uint8)[None, :]))
        self.size += len(data)

    def column(self, name: str, dtype: str, values: object, width: int = 1) -> None:
        """``values``: n values (width 1) or n rows of ``width``; integer fields must be integers
        inside the type's range (as ``struct`` requires of the one-message encoders)."""
        a = np.asarray(values)
        if a.shape != ((self.n,) if width == 1 else (self.n, width)):
            raise ValueError(f"CDR field {name}: {a.shape} values, expected {self.n} "
                             f"x {width}")
        dt = np.dtype(dtype)
        if dt.kind in "iu" and a.size:
            if a.dtype.kind not in "iub":
                raise ValueError(f"CDR field {name}: {a.dtype} values, expected integers")
            info = np.iinfo(dt)
            lo, hi = int(a.min()), int(a.max())
            if lo < info.min or hi > info.max:
                raise ValueError(f"CDR field {name}: values {lo}..{hi} outside {dt.name}'s "
                                 f"range {info.min}..{info.max}")
        col = np.ascontiguousarray(a, dtype=dt).reshape(self.n, width)
        self.align(dt.itemsize)
        self.fields.append((self.size, col.view(np.uint8)))
        self.size += dt.itemsize * width

    def string(self, s: str) -> None:
        data = s.encode()
        self.align(4)
        self.const(struct.pack("<I", len(data) + 1) + data + b"\x00")

    def header(self, stamps_ns: object, frame_id: str) -> None:
        sec, nsec = np.divmod(np.asarray(stamps_ns, np.int64), 1_000_000_000)
        self.column("header.stamp.sec", "<i4", sec)
        self.column("header.stamp.nanosec", "<u4", nsec)
        self.string(frame_id)

    def f64_seq(self, name: str, values: object, length: int) -> None:
        self.align(4)
        self.const(struct.pack("<I", length))
        if length:
            self.column(name, "<f8", values, length)

    def messages(self) -> list[bytes]:
        """The n messages' bytes (padding zero, as ``CdrWriter`` writes it)."""
        size = self.size
        out = np.zeros((self.n, size), np.uint8)
        for offset, col in self.fields:
            out[:, offset: offset + col.shape[1]] = col
        buf = out.tobytes()
        return [buf[i: i + size] for i in range(0, len(buf), size)]


def biotac_many(stamps_ns: Sequence[int], frame_id: str, pdc: Sequence[int],
                tdc: Sequence[int], tac: Sequence[int], pac: Sequence[Sequence[int]],
                electrodes: Sequence[Sequence[int]]) -> list[bytes]:
    """``biotac`` for n frames of one sensor: ``pac`` n x 22, ``electrodes`` n x 19."""
    w = CdrColumns(len(stamps_ns))
    w.header(stamps_ns, frame_id)
    w.column("pdc", "<i2", pdc)
    w.column("tdc", "<i2", tdc)
    w.column("tac", "<i2", tac)
    w.column("pac", "<i2", pac, 22)
    w.column("electrodes", "<i2", electrodes, 19)
    return w.messages()


def wrench_stamped_many(stamps_ns: Sequence[int], frame_id: str,
                        wrench: Sequence[Sequence[float]]) -> list[bytes]:
    """``wrench_stamped`` for n readings (n x 6: force, torque)."""
    w = CdrColumns(len(stamps_ns))
    w.header(stamps_ns, frame_id)
    w.column("wrench", "<f8", wrench, 6)
    return w.messages()


def joint_state_many(stamps_ns: Sequence[int], frame_id: str, names: Sequence[str],
                     position: Sequence[Sequence[float]], velocity: Sequence[Sequence[float]],
                     effort: Sequence[Sequence[float]]) -> list[bytes]:
    """``joint_state`` for n states of the same joints (each of the three n x len(names))."""
    w = CdrColumns(len(stamps_ns))
    w.header(stamps_ns, frame_id)
    w.align(4)
    w.const(struct.pack("<I", len(names)))
    for n in names:
        w.string(n)
    for field, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        w.f64_seq(field, values, len(names))
    return w.messages()


def biotac(stamp_ns: int, frame_id: str, pdc: int, tdc: int, tac: int,
           pac: Sequence[int], electrodes: Sequence[int]) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.pack("3h", 2, pdc, tdc, tac)
    w.pack("22h", 2, *pac)
    w.pack("19h", 2, *electrodes)
    return w.bytes()


def wrench_stamped(stamp_ns: int, frame_id: str, wrench: Sequence[float]) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.pack("6d", 8, *wrench)
    return w.bytes()


def joint_state(stamp_ns: int, frame_id: str, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float], effort: Sequence[float]) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.pack("I", 4, len(names))
    for n in names:
        w.string(n)
    w.f64_seq(position)
    w.f64_seq(velocity)
    w.f64_seq(effort)
    return w.bytes()


def trial_event(stamp_ns: int, frame_id: str, event: str, trial_id: int, session: int,
                replicate: int, commanded_angle: float, speed: float, distance: float,
                grip_level: str, grip_force: float) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.string(event)
    w.pack("IHH", 4, trial_id, session, replicate)
    w.pack("3d", 8, commanded_angle, speed, distance)
    w.string(grip_level)
    w.pack("d", 8, grip_force)
    return w.bytes()


def contact_event(stamp_ns: int, frame_id: str, event: str, contact_id: int,
                  finger: str) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.string(event)
    w.pack("I", 4, contact_id)
    w.string(finger)
    return w.bytes()


def tension_control(stamp_ns: int, frame_id: str, phase: int, active: bool,
                    values: Sequence[float]) -> bytes:
    """mfm_msgs/msg/TensionControl; ``values`` are its 21 float64 fields in schema order."""
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.pack("B?", 1, phase, active)
    w.pack("21d", 8, *values)
    return w.bytes()


def phase_event(stamp_ns: int, frame_id: str, phase: str, event: str) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.string(phase)
    w.string(event)
    return w.bytes()


def pose_stamped(stamp_ns: int, frame_id: str, position: Sequence[float],
                 orientation: Sequence[float]) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.pack("7d", 8, *position, *orientation)
    return w.bytes()


def pose_array(stamp_ns: int, frame_id: str, positions: Sequence[Sequence[float]]) -> bytes:
    """geometry_msgs/msg/PoseArray of points (identity orientations)."""
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.pack("I", 4, len(positions))
    for p in positions:
        w.pack("7d", 8, float(p[0]), float(p[1]), float(p[2]), 0.0, 0.0, 0.0, 1.0)
    return w.bytes()
