"""Recovering the complete part of a truncated MCAP file or ROS1 bag, or of a ROS1 bag that was never indexed.

The damaged file is read front to back until the first record that is cut (or fails its checks); what came
before is written to a new, indexed file of the same format (mcap's and rosbags' own writers), message by
message with the same channels/connections, times and raw bytes, in file order.

What counts as complete:
- a top-level record whose declared length fits in the file (and, for an MCAP chunk, whose CRC matches);
- inside the chunk that the cut falls into, every record that lies wholly within the part of its payload that
  can be decoded: all of what is there for an uncompressed chunk, the complete blocks/frames for lz4, zstd and
  bz2 (streaming decompressors give out only what they have fully decoded). Messages recorded before the cut
  are worth keeping, and the default recorders write chunks of about 1 MiB uncompressed, mostly images;
- a chunk that is whole but damaged (bad CRC, undecodable, records that do not fill it) ends the salvage:
  nothing in or after it is kept, since a damaged message cannot be told from a good one.
Messages on a channel or connection that was never announced cannot be written; they are counted in `reason`.

`good_bytes` is the end of the last complete top-level record: what a reader that ignores partial chunks
could use. Messages recovered from the cut chunk are counted in `messages` and named in `reason`.
"""

from __future__ import annotations

import bz2
import io
import os
import struct
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

import lz4.frame
import zstandard
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Writer as BagWriter
from rosbags.rosbag1.reader import Header as BagHeader
from rosbags.rosbag1.reader import ReaderError, RecordType, decompressors, read_uint32
from rosbags.typesys.msg import normalize_msgtype

from tactool.errors import SourceError
from tactool.sources.mcap import MCAP_MAGIC
from tactool.sources.util import describe

BAG_MAGIC = b"#ROSBAG V2.0\n"
_FOOTER_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
_PIECE = 1 << 16  # compressed bytes fed to a decompressor at a time, so damage keeps what came before it
_MCAP_COMPRESSION = {"": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
_BAG_COMPRESSION = {"bz2": BagWriter.CompressionFormat.BZ2, "lz4": BagWriter.CompressionFormat.LZ4}


@dataclass(frozen=True)
class SalvageReport:
    source: Path  # the damaged file
    repaired: Path  # a valid, indexed file of the same format holding the complete part
    format: str  # "mcap" | "rosbag1"
    file_size: int  # bytes of the damaged file
    good_bytes: int  # end of the last complete top-level record
    messages: int  # messages recovered
    per_topic: dict[str, int]
    last_log_time_ns: int | None  # latest log time among the recovered messages
    reason: str  # what was wrong, one line

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["source"], out["repaired"] = str(self.source), str(self.repaired)
        out["per_topic"] = dict(self.per_topic)
        return out


@dataclass
class _Tally:
    """What was written so far, and how the scan ended."""

    per_topic: dict[str, int] = field(default_factory=dict)
    last: int | None = None
    good: int = 0
    reason: str = ""
    unknown: int = 0  # messages on a channel/connection never announced: cannot be written

    def add(self, topic: str, t: int) -> None:
        self.per_topic[topic] = self.per_topic.get(topic, 0) + 1
        self.last = t if self.last is None else max(self.last, t)

    @property
    def messages(self) -> int:
        return sum(self.per_topic.values())


def needs_salvage(path: Path) -> bool:
    """True for an MCAP file or ROS1 bag that is cut short or lacks a readable index (summary / bag index).

    False for intact files, folders and other formats, and for an MCAP file written without a summary on
    purpose (its footer is there; it is read as a stream). Reads the head and the index only."""
    path = Path(path)
    try:
        if not path.is_file():
            return False
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(BAG_MAGIC))
            if head.startswith(MCAP_MAGIC):
                return not _mcap_intact(f, size)
            if head == BAG_MAGIC:
                return not _bag_intact(f, size)
    except OSError:
        return False  # opening it reports why
    return False


def salvage(path: Path, workdir: Path) -> SalvageReport:
    """Write the complete part of `path` to workdir/<its name> (replacing a file of that name) and say what was
    cut. Raises SourceError naming the file when no message is recoverable or it is not an MCAP/ROS1 file."""
    path, workdir = Path(path), Path(workdir)
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(BAG_MAGIC))
    except OSError as err:
        raise SourceError(path, f"cannot read: {err}") from err
    if not head:
        raise SourceError(path, "empty file (0 bytes): nothing to salvage")
    if head.startswith(MCAP_MAGIC):
        fmt, run = "mcap", _salvage_mcap
    elif head == BAG_MAGIC:
        fmt, run = "rosbag1", _salvage_bag
    else:
        raise SourceError(path, "not an MCAP file or ROS1 (v2.0) bag, or cut inside its magic: nothing to salvage")
    workdir.mkdir(parents=True, exist_ok=True)
    repaired = workdir / path.name
    if repaired.resolve() == path.resolve():
        raise SourceError(path, f"salvage would overwrite the file itself: choose a workdir other than {workdir}")
    tmp = workdir / f".{path.name}.salvage-tmp"
    tmp.unlink(missing_ok=True)
    try:
        tally = run(path, size, tmp)
        if not tally.messages:
            raise SourceError(path, f"{tally.reason}: no message is complete, nothing to salvage")
        os.replace(tmp, repaired)
    except SourceError:
        raise
    except Exception as err:  # the writers and decoders raise their own errors
        raise SourceError(path, f"salvage failed: {describe(err)}") from err
    finally:
        tmp.unlink(missing_ok=True)
    reason = tally.reason
    if tally.unknown:
        reason += f"; dropped {tally.unknown} messages on channels never announced"
    return SalvageReport(source=path, repaired=repaired, format=fmt, file_size=size, good_bytes=tally.good,
                         messages=tally.messages, per_topic=dict(sorted(tally.per_topic.items())),
                         last_log_time_ns=tally.last, reason=reason)


def _decoded_prefix(compression: str, data: bytes) -> bytes:
    """As much of a (possibly cut) compressed payload as decodes; streaming decoders emit only whole blocks."""
    dec: Callable[[bytes], bytes]
    if compression in ("", "none"):
        return data
    if compression == "lz4":
        dec = lz4.frame.LZ4FrameDecompressor().decompress
    elif compression == "zstd":
        dec = zstandard.ZstdDecompressor().decompressobj().decompress
    elif compression == "bz2":
        dec = bz2.BZ2Decompressor().decompress
    else:
        return b""
    out = bytearray()
    for i in range(0, len(data), _PIECE):
        try:
            out += dec(data[i:i + _PIECE])
        except Exception:  # damage after the cut point is expected; keep what decoded before it
            break
    return bytes(out)


# -- MCAP ---------------------------------------------------------------------------------------------------

class _Exact:
    """A file, read from its start, whose reads past the end raise EndOfFile before reading: a cut is then
    told from damage (mcap raises struct.error for a cut inside a fixed-size field), and a length field of a
    cut record is never allocated. `pos` is where the last record given out ends: the stream reader does not
    say."""

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self._size = size
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        if n < 0:
            n = self._size - self.pos
        if self.pos + n > self._size:
            raise EndOfFile(f"{n} bytes wanted at byte {self.pos}, {self._size - self.pos} left")
        data = self._f.read(n)
        self.pos += len(data)
        return data


def _mcap_intact(f: BinaryIO, size: int) -> bool:
    if size < 2 * len(MCAP_MAGIC) + _FOOTER_SIZE:
        return False
    f.seek(size - len(MCAP_MAGIC) - _FOOTER_SIZE)
    tail = f.read()
    if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC or tail[0] != Opcode.FOOTER:
        return False
    summary_start = struct.unpack_from("<Q", tail, 9)[0]
    if summary_start == 0:
        return True
    f.seek(0)
    try:
        SeekingReader(cast(IO[bytes], f), record_size_limit=size).get_summary()
    except Exception:  # a damaged or cut summary
        return False
    return True


def _first_compression(f: BinaryIO, size: int) -> str:
    """Compression of the first chunk, found by walking the record frames (no payload is read)."""
    pos = len(MCAP_MAGIC)
    while pos + 9 <= size:
        f.seek(pos)
        op, length = struct.unpack("<BQ", f.read(9))
        if op == Opcode.CHUNK:
            body = f.read(32)
            if len(body) == 32:
                n = struct.unpack_from("<I", body, 28)[0]
                return f.read(n).decode(errors="replace")
            return ""
        if op in (Opcode.MESSAGE, Opcode.DATA_END, Opcode.FOOTER):  # unchunked, or no chunk at all
            break
        pos += 9 + length
    return ""


def _cut_chunk_records(f: BinaryIO, start: int) -> list[McapRecord]:
    """The complete records inside the decodable part of the cut chunk record at `start`."""
    f.seek(start + 9)
    fixed = f.read(32)  # start/end time, uncompressed size and crc, compression length
    if len(fixed) < 32:
        return []
    compression = f.read(struct.unpack_from("<I", fixed, 28)[0]).decode(errors="replace")
    raw_len = f.read(8)
    if len(raw_len) < 8:
        return []
    data = _decoded_prefix(compression, f.read(struct.unpack("<Q", raw_len)[0]))
    end = pos = 0
    while pos + 9 <= len(data):
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
        if pos <= len(data):
            end = pos
    # Handed to mcap as an uncompressed chunk of just the complete records, so mcap parses them.
    whole = Chunk(compression="", data=data[:end], message_start_time=0, message_end_time=0, uncompressed_crc=0,
                  uncompressed_size=end)
    return breakup_chunk(whole)


class _McapCopy:
    """Writes the records read, mapping the source's schema and channel ids onto the writer's."""

    def __init__(self, out: IO[bytes], header: Header, compression: str, tally: _Tally) -> None:
        self.writer = McapWriter(out, compression=_MCAP_COMPRESSION.get(compression, CompressionType.ZSTD))
        self.writer.start(profile=header.profile, library=header.library)
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, tuple[int, str]] = {}
        self.tally = tally

    def add(self, rec: McapRecord) -> None:
        w = self.writer
        if isinstance(rec, Schema):
            if rec.id not in self.schemas:  # the summary repeats schemas and channels
                self.schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in self.channels:
                sid = self.schemas.get(rec.schema_id, 0)
                self.channels[rec.id] = (w.register_channel(rec.topic, rec.message_encoding, sid,
                                                            dict(rec.metadata)), rec.topic)
        elif isinstance(rec, Message):
            if rec.channel_id not in self.channels:
                self.tally.unknown += 1
                return
            cid, topic = self.channels[rec.channel_id]
            w.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time,
                          sequence=rec.sequence)
            self.tally.add(topic, rec.log_time)
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))


def _op_name(op: int) -> str:
    try:
        return Opcode(op).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown (opcode 0x{op:02x})"


def _salvage_mcap(path: Path, size: int, tmp: Path) -> _Tally:
    tally = _Tally()
    copy: _McapCopy | None = None
    data_end = complete = False
    failure: Exception | None = None
    with path.open("rb") as f, tmp.open("xb") as out:
        compression = _first_compression(f, size)
        f.seek(0)
        src = _Exact(f, size)
        records = StreamReader(cast(IO[bytes], src), emit_chunks=True, record_size_limit=None).records
        while True:
            try:
                rec = next(records)
                inner = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]
            except StopIteration:
                break
            except Exception as err:  # EndOfFile at the cut; McapError, CRC, struct.error for damage
                failure = err
                break
            if isinstance(rec, Header):
                copy = _McapCopy(out, rec, compression, tally)
            elif copy is None:
                failure = ValueError(f"{type(rec).__name__} record before the header")
                break
            for r in inner:
                copy.add(r)
            data_end |= isinstance(rec, DataEnd)
            complete |= isinstance(rec, Footer)
            tally.good = src.pos
        if copy is None:
            if isinstance(failure, EndOfFile):
                tally.reason = f"cut at byte {size} inside the header"
            else:
                tally.reason = f"damaged header: {describe(failure or ValueError('no header record'))}"
            return tally
        if failure is None and complete:
            tally.reason, tally.good = "no damage found", size
        elif data_end:
            tally.reason = f"cut at byte {size} in the summary section; all data complete"
        elif tally.good >= size:
            tally.reason = f"cut at byte {size} between records (no data end, summary or footer)"
        else:
            f.seek(tally.good)
            kind = _op_name(f.read(1)[0])
            if not isinstance(failure, EndOfFile):
                tally.reason = f"damaged {kind} record at byte {tally.good}: {describe(failure or ValueError())}"
            else:
                tally.reason = f"cut at byte {size} inside a {kind} record starting at byte {tally.good}"
                if kind == "chunk":
                    before = tally.messages
                    for r in _cut_chunk_records(f, tally.good):
                        copy.add(r)
                    tally.reason += f"; kept {tally.messages - before} complete messages of it"
        copy.writer.finish()
    return tally


# -- ROS1 bags ----------------------------------------------------------------------------------------------

@dataclass
class _BagRecord:
    start: int
    header: BagHeader | None  # None when the cut falls in the record header
    data: bytes  # all of it, or the part before the cut
    complete: bool


def _read_record(src: BinaryIO, start: int, size: int) -> _BagRecord:
    """One record at `start` of a stream of `size` bytes; rosbags' ReaderError for a damaged header."""
    src.seek(start)
    head = src.read(4)
    if len(head) < 4 or start + 8 + int.from_bytes(head, "little") > size:
        return _BagRecord(start, None, b"", False)
    src.seek(start)
    header = BagHeader.read(src)
    n = read_uint32(src)
    data = src.read(n)
    return _BagRecord(start, header, data, len(data) == n)


def _fields(data: bytes) -> BagHeader:
    """A connection record's data: header fields, as rosbags reads them after a length prefix."""
    return BagHeader.read(io.BytesIO(len(data).to_bytes(4, "little") + data))


def _chunk_records(raw: bytes) -> tuple[list[tuple[BagHeader, bytes]], bool]:
    """The complete records of a chunk's (possibly cut) uncompressed payload, and whether they fill it."""
    src, pos = io.BytesIO(raw), 0
    out: list[tuple[BagHeader, bytes]] = []
    while pos < len(raw):
        try:
            rec = _read_record(src, pos, len(raw))
        except ReaderError:
            return out, False
        if rec.header is None or not rec.complete:
            return out, False
        out.append((rec.header, rec.data))
        pos = src.tell()
    return out, True


def _bag_intact(f: BinaryIO, size: int) -> bool:
    try:
        bag = _read_record(f, len(BAG_MAGIC), size)
        if bag.header is None or not bag.complete:
            return False
        index_pos = bag.header.get_uint64("index_pos")
        if not len(BAG_MAGIC) < index_pos < size:
            return False
        f.seek(index_pos)
        for _ in range(bag.header.get_uint32("conn_count")):
            BagHeader.read(f, RecordType.CONNECTION)
            BagHeader.read(f)
        for _ in range(bag.header.get_uint32("chunk_count")):
            BagHeader.read(f, RecordType.CHUNK_INFO)
            if len(f.read(n := read_uint32(f))) != n:
                return False
    except (ReaderError, ValueError):  # cut or damaged index
        return False
    return True


class _BagCopy:
    def __init__(self, tmp: Path, compression: str, tally: _Tally) -> None:
        self.writer = BagWriter(tmp)
        if compression in _BAG_COMPRESSION:
            self.writer.set_compression(_BAG_COMPRESSION[compression])
        self.writer.open()
        self.conns: dict[int, Connection] = {}
        self.same: dict[tuple[str, ...], Connection] = {}  # rosbags refuses identical connections twice
        self.tally = tally

    def connection(self, header: BagHeader, data: bytes) -> None:
        cid = header.get_uint32("conn")
        if cid in self.conns:
            return
        info = _fields(data)
        topic = header.get_string("topic")
        msgtype = normalize_msgtype(info.get_string("type"))
        msgdef, md5 = info.get_string("message_definition"), info.get_string("md5sum")
        callerid = info.get_string("callerid") if "callerid" in info else None
        latching_raw = info.get_string("latching") if "latching" in info else ""
        latching = int(latching_raw) if latching_raw else None
        key = (topic, msgtype, msgdef, md5, str(callerid), str(latching))
        if key not in self.same:
            self.same[key] = self.writer.add_connection(topic, msgtype, msgdef=msgdef, md5sum=md5,
                                                        callerid=callerid, latching=latching)
        self.conns[cid] = self.same[key]

    def message(self, header: BagHeader, data: bytes) -> None:
        conn = self.conns.get(header.get_uint32("conn"))
        if conn is None:
            self.tally.unknown += 1
            return
        t = header.get_time("time")
        self.writer.write(conn, t, data)
        self.tally.add(conn.topic, t)

    def records(self, recs: list[tuple[BagHeader, bytes]]) -> None:
        """Connection and message records; rosbags' ReaderError for a record that lacks a field."""
        for header, data in recs:
            op = header.get_uint8("op")
            if op == RecordType.CONNECTION:
                self.connection(header, data)
            elif op == RecordType.MSGDATA:
                self.message(header, data)


def _salvage_bag(path: Path, size: int, tmp: Path) -> _Tally:
    tally = _Tally()
    with path.open("rb") as f:
        bag = _read_record(f, len(BAG_MAGIC), size)
        if bag.header is None or not bag.complete:
            tally.reason = f"cut at byte {size} inside the bag header record"
            return tally
        index_pos = bag.header.get_uint64("index_pos")
        pos = tally.good = f.tell()
        copy: _BagCopy | None = None
        try:
            while pos < size:
                rec = _read_record(f, pos, size)
                op = rec.header.get_uint8("op") if rec.header else None
                compression = rec.header.get_string("compression") if rec.header and op == RecordType.CHUNK else ""
                if copy is None:  # made at the first record, so that the output keeps the chunks' compression
                    copy = _BagCopy(tmp, compression, tally)
                if not rec.complete and index_pos and pos >= index_pos:
                    tally.reason = f"cut at byte {size} inside the index (at byte {index_pos}); all chunks complete"
                    break
                if not rec.complete:
                    tally.reason = f"cut at byte {size} inside {_bag_kind(op)} starting at byte {pos}"
                    if op == RecordType.CHUNK:
                        before = tally.messages
                        copy.records(_chunk_records(_decoded_prefix(compression, rec.data))[0])
                        tally.reason += f"; kept {tally.messages - before} complete messages of it"
                    break
                if op == RecordType.CHUNK:
                    if compression not in decompressors:
                        tally.reason = f"chunk at byte {pos} has unsupported compression {compression!r}"
                        break
                    try:
                        recs, whole = _chunk_records(decompressors[compression](rec.data))
                    except Exception as err:  # lz4/bz2 errors of a damaged payload
                        tally.reason = f"damaged chunk at byte {pos}: {describe(err)}"
                        break
                    if not whole:
                        tally.reason = f"damaged chunk at byte {pos}: a record inside it is cut or malformed"
                        break
                    copy.records(recs)
                elif op in (RecordType.CONNECTION, RecordType.MSGDATA):
                    copy.records([(cast(BagHeader, rec.header), rec.data)])
                pos = tally.good = f.tell()
            else:
                if index_pos == 0:
                    tally.reason = "no index (recording not closed cleanly); all records complete"
                elif index_pos >= size:
                    tally.reason = f"cut at byte {size} between records; the index (at byte {index_pos}) is missing"
                else:
                    tally.reason = "no damage found"
        except ReaderError as err:  # a record header that is there but cannot be parsed
            tally.reason = f"damaged record at byte {pos}: {describe(err)}"
        finally:
            if copy is not None:
                copy.writer.close()
    return tally


def _bag_kind(op: int | None) -> str:
    if op is None:
        return "a record header"
    names: dict[int, str] = {RecordType.CHUNK: "chunk", RecordType.CONNECTION: "connection",
                             RecordType.MSGDATA: "message data", RecordType.IDXDATA: "index data",
                             RecordType.CHUNK_INFO: "chunk info"}
    return f"a {names.get(op, f'op 0x{op:02x}')} record"

