"""Plain MCAP files (including the storage files of rosbag2-mcap bags) through the `mcap` package.

The indexed reader is used when the summary section describes every channel; otherwise (no summary, no chunk
indexes, or a summary that lacks schemas/channels, which the indexed reader answers with KeyError) the file is
read as a stream. Messages are deserialised with rosbags from the schema text (ros2msg, ros2idl, ros1msg),
which also reads ROS1 field names such as FrankaState's tau_J; mcap_ros2 is the fallback for ros2msg schemas
rosbags cannot parse. `raw_messages` yields the stored bytes of any encoding by the same reading path, and
`decode` deserialises one of them as `messages` does.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, MessageIndex, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from tactool.decode.registry import normalize_msgtype
from tactool.errors import SourceError
from tactool.sources.base import Message, TopicInfo
from tactool.sources.typestore import store_from_schema
from tactool.sources.util import describe as _describe

MCAP_MAGIC = b"\x89MCAP0\r\n"
EPISODE_METADATA = "tactool.episode"
_MAX_RECORD = 4 * 2**30

Decoder = Callable[[bytes], Any]


@dataclass
class _Stats:
    count: int = 0
    first: int | None = None
    last: int | None = None

    def add(self, t: int, n: int = 1) -> None:
        self.count += n
        self.first = t if self.first is None else min(self.first, t)
        self.last = t if self.last is None else max(self.last, t)


@dataclass
class _Layout:
    """What the file holds, from its summary or from one pass over the stream."""

    indexed: bool  # the indexed reader can serve messages
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    stats: dict[int, _Stats] = field(default_factory=dict)  # by channel id
    counts_known: bool = True  # advertised counts exist (statistics or indexes or a full scan)
    in_order: bool = True  # stream order is log-time order (matters only when not indexed)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # metadata records by name


def _usable_summary(summary: Summary | None) -> bool:
    if summary is None or not summary.chunk_indexes or not summary.channels:
        return False
    ids = {cid for ci in summary.chunk_indexes for cid in ci.message_index_offsets}
    if not ids.issubset(summary.channels):
        return False
    if any(c.schema_id and c.schema_id not in summary.schemas for c in summary.channels.values()):
        return False
    stats = summary.statistics
    if not ids and (stats is None or stats.channel_count != len(summary.channels)):
        return False
    return stats is None or set(stats.channel_message_counts).issubset(summary.channels)


def _index_stats(stream: IO[bytes], summary: Summary, limit: int) -> dict[int, _Stats] | None:
    """Per-channel count and first/last log time from the message indexes; cheap (no chunk is read)."""
    out: dict[int, _Stats] = {}
    for ci in summary.chunk_indexes:
        if not ci.message_index_offsets:
            return None
        for cid, offset in ci.message_index_offsets.items():
            stream.seek(offset)
            rec = next(StreamReader(stream, skip_magic=True, record_size_limit=limit).records)
            if not isinstance(rec, MessageIndex):
                raise ValueError(f"expected a message index at offset {offset}, found {type(rec).__name__}")
            st = out.setdefault(cid, _Stats())
            for t, _ in rec.records:
                st.add(t)
    return out


def read_layout(path: Path, stream: IO[bytes]) -> _Layout:
    size = path.stat().st_size
    limit = min(size, _MAX_RECORD)
    summary: Summary | None = None
    stream.seek(0)
    try:
        summary = SeekingReader(stream, record_size_limit=limit).get_summary()
    except Exception:  # any damage in the summary: fall back to reading the stream
        summary = None
    if summary is not None and _usable_summary(summary):
        lay = _Layout(indexed=True, channels=dict(summary.channels), schemas=dict(summary.schemas))
        idx = _index_stats(stream, summary, limit)
        st = summary.statistics
        if idx is not None:
            lay.stats = idx
        if st is not None:
            for cid, n in st.channel_message_counts.items():
                lay.stats.setdefault(cid, _Stats()).count = n
        lay.counts_known = idx is not None or st is not None
        if lay.counts_known:
            if summary.metadata_indexes:
                stream.seek(0)
                lay.metadata = {m.name: dict(m.metadata)
                                for m in SeekingReader(stream, record_size_limit=limit).iter_metadata()}
            return lay
    # One pass without decoding; also tells whether the stream is in log-time order.
    stream.seek(0)
    lay = _Layout(indexed=False)
    latest = -1
    for rec in StreamReader(stream, record_size_limit=limit).records:
        if isinstance(rec, Schema):
            lay.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            lay.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            lay.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, McapMessage):
            if rec.channel_id not in lay.channels:
                raise ValueError(f"message on channel {rec.channel_id} that was never announced")
            lay.stats.setdefault(rec.channel_id, _Stats()).add(rec.log_time)
            lay.in_order &= rec.log_time >= latest
            latest = max(latest, rec.log_time)
    return lay


def mcap_topic_stats(path: Path) -> dict[str, tuple[int, int | None, int | None]]:
    """{topic: (count, first_ns, last_ns)} of one MCAP file; {} when it cannot be read cheaply."""
    try:
        with path.open("rb") as f:
            lay = read_layout(path, f)
    except Exception:  # only a helper for start/end times; the reader reports damage
        return {}
    return _by_topic(lay)


def _by_topic(lay: _Layout) -> dict[str, tuple[int, int | None, int | None]]:
    out: dict[str, _Stats] = {}
    for cid, ch in lay.channels.items():
        st = lay.stats.get(cid, _Stats())
        agg = out.setdefault(ch.topic, _Stats())
        agg.count += st.count
        for t in (st.first, st.last):
            if t is not None:
                agg.add(t, 0)
    return {k: (v.count, v.first, v.last) for k, v in out.items()}


@dataclass(frozen=True)
class RawMessage:
    """One stored message before deserialisation, with what its channel and schema say about it."""

    topic: str
    channel_id: int
    message_encoding: str
    schema_name: str | None  # None on a schemaless channel (schema id 0)
    schema_encoding: str | None
    index: int  # within its topic, in reading order (as `Message.index`)
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class McapSource:
    format = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.notes: list[str] = []
        self._layout: _Layout | None = None
        self._decoders: dict[int, Decoder] = {}  # by schema id: unique within this one file only
        self._ros2_factory: Any = None

    def __enter__(self) -> McapSource:
        self._read_layout()
        return self

    def __exit__(self, *exc: object) -> None:
        self._decoders.clear()

    def _read_layout(self) -> _Layout:
        if self._layout is None:
            try:
                with self.path.open("rb") as f:
                    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                        raise SourceError(self.path, "not an MCAP file (bad magic)")
                    self._layout = read_layout(self.path, f)
            except SourceError:
                raise
            except Exception as err:  # mcap raises McapError, struct.error, EOF, ...
                raise SourceError(self.path, f"damaged or truncated MCAP file: {_describe(err)}") from err
            if not self._layout.indexed:
                self.notes.append("no usable summary/index: read as a stream")
        return self._layout

    @property
    def episode(self) -> dict[str, Any]:
        """operator / success / notes from the "tactool.episode" metadata record that `tactool record`
        writes (as the folder format's episode.json); {} for other files."""
        meta = self._read_layout().metadata.get(EPISODE_METADATA, {})
        out: dict[str, Any] = {k: meta[k] for k in ("operator", "notes") if meta.get(k)}
        if meta.get("success") in ("true", "false"):
            out["success"] = meta["success"] == "true"
        return out

    def topics(self) -> list[TopicInfo]:
        lay = self._read_layout()
        types: dict[str, str] = {}
        for ch in sorted(lay.channels.values(), key=lambda c: c.id):
            schema = lay.schemas.get(ch.schema_id)
            types.setdefault(ch.topic, normalize_msgtype(schema.name) if schema else "")
        return [TopicInfo(name=t, msgtype=types[t], count=n, start_ns=a, end_ns=b)
                for t, (n, a, b) in sorted(_by_topic(lay).items())]

    def _decoder(self, channel: Channel, schema: Schema | None) -> Decoder:
        if schema is not None and schema.id in self._decoders:
            return self._decoders[schema.id]
        enc, senc = channel.message_encoding, schema.encoding if schema else ""
        if schema is None or (enc, senc) not in {("cdr", "ros2msg"), ("cdr", "ros2idl"), ("ros1", "ros1msg")}:
            raise SourceError(self.path, f"message encoding {enc!r} with schema encoding {senc!r} is not "
                              "supported (supported: cdr with ros2msg/ros2idl, ros1 with ros1msg)",
                              topic=channel.topic)
        name = normalize_msgtype(schema.name)
        fn: Decoder
        try:
            store = store_from_schema(schema.name, senc, schema.data.decode())
            if enc == "ros1":
                fn = lambda raw: store.deserialize_ros1(raw, name)  # noqa: E731
            else:
                fn = lambda raw: store.deserialize_cdr(raw, name)  # noqa: E731
        except Exception as err:  # rosbags could not parse the schema: try mcap_ros2
            if senc != "ros2msg":
                raise SourceError(self.path, f"cannot parse schema {schema.name}: {_describe(err)}",
                                  topic=channel.topic) from err
            fn = self._ros2_fallback(channel, schema, err)
        self._decoders[schema.id] = fn
        return fn

    def _ros2_fallback(self, channel: Channel, schema: Schema, first: Exception) -> Decoder:
        from mcap_ros2.decoder import DecoderFactory

        if self._ros2_factory is None:
            self._ros2_factory = DecoderFactory()
        try:
            with contextlib.redirect_stderr(io.StringIO()):  # its vendored parser prints parse errors
                fn = self._ros2_factory.decoder_for(channel.message_encoding, schema)
        except Exception as err:
            raise SourceError(self.path, f"cannot parse schema {schema.name}: {_describe(first)}; "
                              f"mcap_ros2: {_describe(err)}", topic=channel.topic) from err
        if fn is None:
            raise SourceError(self.path, f"cannot parse schema {schema.name}: {_describe(first)}",
                              topic=channel.topic)
        return fn

    def channels(self) -> dict[int, Channel]:
        """Every channel the file announces, by id (the summary's when the file is read through its index)."""
        return dict(self._read_layout().channels)

    def schemas(self) -> dict[int, Schema]:
        """Every schema the file announces, by id."""
        return dict(self._read_layout().schemas)

    def _wanted(self, topics: Iterable[str] | None) -> set[str]:
        by_topic = _by_topic(self._read_layout())
        wanted = set(by_topic) if topics is None else set(topics)
        if unknown := sorted(wanted - set(by_topic)):
            raise SourceError(self.path, f"no such topic(s) {', '.join(unknown)}; the file has "
                              f"{', '.join(sorted(by_topic)) or 'none'}")
        return wanted

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """The stored messages of `topics` (all when None), not deserialised, whatever their encoding: the same
        messages, in the same order and read the same way (index or stream) as `messages` yields them."""
        wanted = self._wanted(topics)
        if wanted:
            yield from self._read(wanted)

    def _read(self, wanted: set[str]) -> Iterator[RawMessage]:
        lay = self._read_layout()
        counts = dict.fromkeys(wanted, 0)
        last_t: int | None = None
        with self.path.open("rb") as f:
            limit = min(self.path.stat().st_size, _MAX_RECORD)
            reader: SeekingReader | NonSeekingReader
            # CRCs checked: a flipped bit inside a chunk must not become a silently wrong pixel or joint angle.
            if lay.indexed:
                reader = SeekingReader(f, validate_crcs=True, record_size_limit=limit)
            else:
                reader = NonSeekingReader(f, validate_crcs=True, record_size_limit=limit)
            # Log-time order, ties in file order: mcap's indexed reader orders by (log time, chunk, position)
            # and its stream reader sorts stably; a stream already in order is passed through as it is.
            it = reader.iter_messages(topics=sorted(wanted), log_time_order=lay.indexed or not lay.in_order)
            while True:
                try:
                    item = next(it)
                except StopIteration:
                    break
                except Exception as err:  # damaged chunk, bad CRC, truncation, ...
                    raise SourceError(self.path, f"damaged data after {sum(counts.values())} messages: "
                                      f"{_describe(err)}", time_ns=last_t) from err
                schema, channel, rec = item
                topic, idx, last_t = channel.topic, counts[channel.topic], rec.log_time
                counts[topic] = idx + 1
                yield RawMessage(topic=topic, channel_id=channel.id, message_encoding=channel.message_encoding,
                                 schema_name=schema.name if schema else None,
                                 schema_encoding=schema.encoding if schema else None, index=idx,
                                 sequence=rec.sequence, log_time_ns=rec.log_time, publish_time_ns=rec.publish_time,
                                 data=rec.data)
        if lay.counts_known:
            by_topic = _by_topic(lay)
            for topic in sorted(wanted):
                if counts[topic] != by_topic[topic][0]:
                    raise SourceError(self.path, f"read {counts[topic]} messages but the summary advertises "
                                      f"{by_topic[topic][0]}: the file is damaged", topic=topic)

    def decode(self, raw: RawMessage) -> Message:
        """One raw message deserialised; SourceError naming topic, index and time when its bytes do not fit
        its schema."""
        lay = self._read_layout()
        channel = lay.channels.get(raw.channel_id)
        if channel is None:
            raise SourceError(self.path, f"no channel with id {raw.channel_id}", topic=raw.topic, index=raw.index)
        schema = lay.schemas.get(channel.schema_id)
        fn = self._decoder(channel, schema)
        try:
            msg = fn(raw.data)
        except Exception as err:  # deserialisers raise struct.error, IndexError, ValueError, ... on bad bytes
            raise SourceError(self.path, f"cannot deserialise {raw.schema_name or '?'}: {_describe(err)}",
                              topic=raw.topic, index=raw.index, time_ns=raw.log_time_ns) from err
        return Message(topic=raw.topic, msgtype=normalize_msgtype(raw.schema_name or ""), index=raw.index,
                       log_time_ns=raw.log_time_ns, msg=msg)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        wanted = self._wanted(topics)
        if not wanted:
            return
        lay = self._read_layout()
        # Decoders first, so an unsupported encoding fails before any message is read.
        for ch in lay.channels.values():
            if ch.topic in wanted and lay.stats.get(ch.id, _Stats()).count:
                self._decoder(ch, lay.schemas.get(ch.schema_id))
        for raw in self._read(wanted):
            yield self.decode(raw)
