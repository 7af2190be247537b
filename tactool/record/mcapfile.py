"""One episode's MCAP file, written as it is recorded.

ROS2 profile, CDR messages with ros2msg schemas (what `ros2 bag record` writes and tactool's synthetic logs
use), so ROS tools and `tactool convert` read it alike. `log_time` is the host receive time, the header
stamp (and `publish_time`) the device's own time. Chunks go to the operating system as soon as they are
complete (unbuffered file) and at least every `flush_s` seconds, so a crash loses at most the chunk in
progress. The file is written as NAME.mcap.part and renamed when the episode is kept.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from tactool.choices import Compression
from tactool.messages import ros as rosmsg
from tactool.messages.records import TOPIC_TASK, Record
from tactool.record.drivers.base import StreamSpec

PART = ".part"
CHECK_METADATA = "tactool.check"  # the quick check after the episode, as JSON
COMPRESSION: dict[Compression, CompressionType] = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4,
                                                  "zstd": CompressionType.ZSTD}


class EpisodeFile:
    """Writes records of the declared streams (plus /task) into `path` + '.part'."""

    def __init__(self, path: Path, streams: list[StreamSpec], chunk_bytes: int = 1 << 20, flush_s: float = 1.0,
                 compression: Compression = "none") -> None:
        self.path = path
        self.part = path.with_name(path.name + PART)
        self.flush_s = flush_s
        self._fh = self.part.open("xb", buffering=0)
        self._writer = McapWriter(cast(IO[bytes], _WriteThrough(self._fh)), chunk_size=chunk_bytes,
                                  compression=COMPRESSION[compression])
        self._writer.start(profile=Profile.ROS2, library="tactool-record")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for spec in [*streams, StreamSpec(TOPIC_TASK, rosmsg.STRING, None)]:
            if spec.msgtype not in self._schemas:
                self._schemas[spec.msgtype] = self._writer.register_schema(
                    spec.msgtype, SchemaEncoding.ROS2, rosmsg.msgdef_ros2(spec.msgtype).encode())
            self._channels[spec.topic] = self._writer.register_channel(spec.topic, MessageEncoding.CDR,
                                                                       self._schemas[spec.msgtype])
        self._last_flush = time.monotonic()
        self.messages = 0

    def write(self, rec: Record) -> None:
        if rec.topic not in self._channels:
            raise KeyError(f"{self.part}: no channel for topic {rec.topic} (the driver did not declare it)")
        _, data = rosmsg.serialize(rec, "ros2")
        self._writer.add_message(self._channels[rec.topic], log_time=rec.log_ns, data=bytes(data),
                                 publish_time=rec.header_ns or rec.log_ns, sequence=rec.seq)
        self.messages += 1
        self.tick()

    def tick(self) -> None:
        """Flush the chunk in progress when the last flush is `flush_s` old (slow streams lose little)."""
        if time.monotonic() - self._last_flush >= self.flush_s:
            self._writer.flush()
            self._last_flush = time.monotonic()

    def finish(self, metadata: dict[str, dict[str, Any]]) -> None:
        """Metadata records (values as JSON where not strings), the summary, fsync; the file stays .part."""
        for name, values in metadata.items():
            self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v)
                                             for k, v in values.items()})
        self._writer.finish()
        os.fsync(self._fh.fileno())
        self._fh.close()

    def abort(self) -> None:
        """Close without a summary (what a crash leaves, minus the lost chunk)."""
        try:
            self._writer.flush()
        finally:
            self._fh.close()


class _WriteThrough:
    """Every write reaches the operating system at once (mcap's writer would wrap a raw file in a buffer
    that it never flushes); partial writes of the raw file are continued."""

    def __init__(self, raw: BinaryIO) -> None:
        self.raw = raw

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = self.raw.write(view)
            view = view[n or 0:]
        return len(data)

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        return None
