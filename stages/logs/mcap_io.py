"""Writing raw logs as MCAP in the ROS 2 layout (profile ros2, ros2msg schemas, CDR messages).

Times are always passed explicitly (simulation clock), chunks are zstd-compressed with CRCs,
and nothing depends on the wall clock, so the same messages give the same bytes.
"""

from __future__ import annotations

from typing import IO

from stages.logs.schemas import SCHEMAS


class RawLogWriter:
    """A thin layer over ``mcap.writer.Writer`` for pre-encoded CDR messages."""

    def __init__(self, stream: IO[bytes], topics: dict[str, str]):
        """``topics`` maps topic name to message type (a key of ``SCHEMAS``)."""
        from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
        from mcap.writer import CompressionType, Writer

        self._w = Writer(stream, compression=CompressionType.ZSTD, enable_crcs=True)
        self._w.start(profile=Profile.ROS2)
        schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        for topic, msgtype in topics.items():
            if msgtype not in schema_ids:
                schema_ids[msgtype] = self._w.register_schema(
                    msgtype, SchemaEncoding.ROS2, SCHEMAS[msgtype].encode())
            self.channels[topic] = self._w.register_channel(
                topic, MessageEncoding.CDR, schema_ids[msgtype])
        self._seq = dict.fromkeys(topics, 0)

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._w.add_message(self.channels[topic], log_time=log_time_ns, data=data,
                            publish_time=log_time_ns, sequence=seq)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, {k: str(v) for k, v in sorted(data.items())})

    def finish(self) -> None:
        self._w.finish()
