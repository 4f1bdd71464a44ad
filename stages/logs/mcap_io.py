"""Writing raw logs as MCAP in the ROS 2 layout (profile ros2, ros2msg schemas, CDR messages).

Times are always passed explicitly (simulation clock), chunks are zstd-compressed with CRCs,
and nothing depends on the wall clock, so the same messages give the same bytes.

``RawLogWriter.write_many`` adds a trial's messages at once. mcap's ``Writer.add_message`` costs
about 6 us a message in Python (a record object, eight small writes, two index updates): 23 ms
of a paper ch3 trial's 225, against 9.4 ms for write_many (AMD EPYC,
benchmarks/bench_record_encode.py). write_many lays the message
records out with numpy and hands them to the writer's chunk builder a chunk's worth at a time,
closing each chunk where ``add_message`` would (the first message that takes the chunk past
``chunk_size``), with the same message indexes and statistics: the file is byte for byte the one
``write`` gives (tests/tactile/test_tactile_record.py, against mcap's own ``add_message``, for
chunks that end inside a batch, channels that first appear mid-chunk, schemas and metadata
before). It uses the writer's private state, so it runs only where that state is the mcap
1.x layout it was written for (checked at start) and falls back to ``write`` elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import IO

import numpy as np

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
        self._topic_ids = {t: k for k, t in enumerate(topics)}
        self._channel_of = np.array([self.channels[t] for t in topics], np.int64)
        self._bulk = all(hasattr(self._w, f"_Writer__{a}") for a in (
            "chunk_builder", "chunk_size", "statistics", "finalize_chunk")) and all(
            hasattr(self._w._Writer__chunk_builder, a) for a in (   # noqa: SLF001
                "record_writer", "message_indices", "num_messages", "message_start_time",
                "message_end_time"))

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._w.add_message(self.channels[topic], log_time=log_time_ns, data=data,
                            publish_time=log_time_ns, sequence=seq)

    def write_many(self, messages: Sequence[tuple[str, int, bytes]]) -> None:
        """``write`` for each (topic, log time, data) in turn, at a fraction of the cost."""
        if not self._bulk or not messages:
            for topic, stamp, data in messages:
                self.write(topic, stamp, data)
            return
        from mcap.records import MessageIndex

        w = self._w
        cb, stats = w._Writer__chunk_builder, w._Writer__statistics      # noqa: SLF001
        limit = w._Writer__chunk_size                                    # noqa: SLF001
        topics, stamps, datas = zip(*messages, strict=True)
        n = len(datas)
        tid = np.fromiter((self._topic_ids[t] for t in topics), np.int64, n)
        seq = np.empty(n, np.int64)
        for k, t in enumerate(self._topic_ids):      # each topic's sequence numbers run on
            at = np.flatnonzero(tid == k)
            seq[at] = self._seq[t] + np.arange(len(at))
            self._seq[t] += len(at)
        head = np.zeros(n, np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                                     ("log", "<u8"), ("pub", "<u8")]))
        sizes = np.fromiter(map(len, datas), np.int64, n)
        log_t = np.asarray(stamps, np.int64)
        ch = self._channel_of[tid]
        head["op"], head["len"], head["ch"] = 0x05, 22 + sizes, ch     # 0x05: Opcode.MESSAGE
        head["seq"], head["log"], head["pub"] = seq, log_t, log_t
        hb = head.tobytes()
        hs = head.itemsize
        rec = hs + sizes                                  # each record's bytes
        channels = ch.tolist()
        times = log_t.tolist()
        for c in dict.fromkeys(channels):         # first seen first, as add_message counts
            stats.channel_message_counts[c] += channels.count(c)
        lo, hi = int(log_t.min()), int(log_t.max())
        stats.message_start_time = lo if stats.message_count == 0 else min(
            lo, stats.message_start_time)
        stats.message_end_time = max(hi, stats.message_end_time)
        stats.message_count += n
        a = 0
        while a < n:
            start = cb.record_writer.count
            ends = start + np.cumsum(rec[a:])             # the chunk's size after each message
            over = np.flatnonzero(ends > limit)
            b = a + (int(over[0]) + 1 if len(over) else n - a)     # add_message closes here
            offsets = (ends[: b - a] - rec[a:b]).tolist()
            parts = []
            for j in range(a, b):
                parts.append(hb[j * hs: (j + 1) * hs])
                parts.append(datas[j])
            cb.record_writer.write(b"".join(parts))
            seg_lo, seg_hi = min(times[a:b]), max(times[a:b])
            cb.message_start_time = seg_lo if cb.num_messages == 0 else min(
                seg_lo, cb.message_start_time)
            cb.message_end_time = max(seg_hi, cb.message_end_time)
            cb.num_messages += b - a
            idx = cb.message_indices
            for j, off in zip(range(a, b), offsets, strict=True):
                c = channels[j]
                if c not in idx:
                    idx[c] = MessageIndex(channel_id=c, records=[])
                idx[c].records.append((times[j], off))
            if cb.record_writer.count > limit:
                w._Writer__finalize_chunk()                               # noqa: SLF001
            a = b

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, {k: str(v) for k, v in sorted(data.items())})

    def finish(self) -> None:
        self._w.finish()
