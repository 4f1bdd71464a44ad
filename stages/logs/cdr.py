"""Fast CDR (little-endian XCDR1, as ROS 2 uses) encoders for the fixed message layouts.

mcap-ros2-support encodes any message from its schema but pays a Python call per field; the
recording stages write about a million messages per session, so these encoders pack each layout
with a few ``struct`` calls. They are tested byte for byte against mcap-ros2-support's decoder
(the independent reference). Alignment is relative to the byte after the 4-byte encapsulation
header; primitives align to their size (8 at most).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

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
