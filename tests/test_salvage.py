"""Salvaging truncated MCAP files and ROS1 bags: the complete part is recovered, in file order, and nothing else.

Synthetic logs (uncompressed chunks, as the generator writes them, re-encoded with each chunk compression the
formats offer) are cut at several offsets; what comes back is compared with the intact file read by mcap's and
rosbags' own readers.
"""

from __future__ import annotations

import heapq
import json
import re
import struct
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Header, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader as BagReader
from rosbags.rosbag1 import Writer as BagWriter

from tactool.errors import SourceError
from tactool.sources import open_log
from tactool.sources.salvage import SalvageReport, needs_salvage, salvage
from tactool.synth import SynthConfig, write_logs
from tests.helpers import REFDATA, schema

FIXTURES = REFDATA / "ros1_tiryoh" / "e2e" / "fixtures"

Raw = tuple[str, int, bytes]  # topic, log time, serialised message
VARIANTS = ("mcap-none", "mcap-lz4", "mcap-zstd", "mcap-unchunked", "rosbag1-none", "rosbag1-lz4", "rosbag1-bz2")
UNCOMPRESSED = ("mcap-none", "mcap-unchunked", "rosbag1-none")
CUTS = ("30%", "55%", "80%", "last-byte", "chunk-end")  # last-byte: one byte short; chunk-end: the 2nd chunk's


def _mcap_raw(path: Path) -> list[Raw]:
    """Messages in file order, as mcap's stream reader gives them."""
    topics: dict[int, str] = {}
    out: list[Raw] = []
    with path.open("rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((topics[rec.channel_id], rec.log_time, rec.data))
    return out


def _bag_raw(path: Path) -> list[Raw]:
    """Messages in file order: rosbags reads in time order; its index entries say where each one lies."""
    with BagReader(path) as bag:
        entries = heapq.merge(*(bag.indexes[c.id] for c in bag.connections))  # the order messages() reads in
        located = []
        for entry, (conn, t, data) in zip(entries, bag.messages(), strict=True):
            assert entry.time == t
            located.append(((entry.chunk_pos, entry.offset), (conn.topic, t, bytes(data))))
    return [raw for _, raw in sorted(located)]


def _raw(path: Path) -> list[Raw]:
    return _mcap_raw(path) if path.suffix == ".mcap" else _bag_raw(path)


def _chunk_ends(path: Path) -> list[tuple[int, int]]:
    """(end offset, message count) of each chunk of an intact file."""
    with path.open("rb") as f:
        if path.suffix == ".mcap":
            summary = SeekingReader(f).get_summary()
            assert summary is not None
            out = []
            for ci in summary.chunk_indexes:
                f.seek(ci.chunk_start_offset)
                chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
                assert isinstance(chunk, Chunk)
                n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
                out.append((ci.chunk_start_offset + ci.chunk_length, n))
            return out
    with BagReader(path) as bag:
        return [(bag.chunks[ci.pos].datapos + bag.chunks[ci.pos].datasize, sum(ci.connection_counts.values()))
                for ci in bag.chunk_infos]


def _message_ends(path: Path, raw: list[Raw]) -> list[int]:
    """File offset where each message's data ends; found by locating the raw bytes, so uncompressed chunks only.
    A message record ends with its data in both formats."""
    data = path.read_bytes()
    ends, pos = [], 0
    for _, _, body in raw:
        at = data.find(body, pos)
        assert at >= 0
        pos = at + len(body)
        ends.append(pos)
    return ends


def _recompress_mcap(src: Path, dst: Path, compression: CompressionType, chunked: bool = True) -> Path:
    with src.open("rb") as f, dst.open("xb") as out:
        w = McapWriter(out, compression=compression, use_chunking=chunked)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for rec in StreamReader(f).records:
            if isinstance(rec, Header):
                w.start(profile=rec.profile, library=rec.library)
            elif isinstance(rec, Schema) and rec.id not in schemas:
                schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channels:
                channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding, schemas[rec.schema_id])
            elif isinstance(rec, Message):
                w.add_message(channels[rec.channel_id], log_time=rec.log_time, data=rec.data,
                              publish_time=rec.publish_time, sequence=rec.sequence)
        w.finish()
    return dst


def _recompress_bag(src: Path, dst: Path, fmt: BagWriter.CompressionFormat) -> Path:
    with BagReader(src) as bag:
        w = BagWriter(dst)
        w.set_compression(fmt)
        with w:
            conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                                            callerid=c.ext.callerid, latching=c.ext.latching)  # type: ignore[union-attr]
                     for c in bag.connections}
            for conn, t, data in bag.messages():
                w.write(conns[conn.id], t, data)
    return dst


@pytest.fixture(scope="module")
def intact(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, list[Raw]]]:
    """Each variant's intact file and its messages in file order."""
    root = tmp_path_factory.mktemp("salvage")
    paths: dict[str, Path] = {}
    for fmt in ("mcap", "rosbag1"):
        [paths[f"{fmt}-none"]] = write_logs(root / fmt, SynthConfig(format=fmt, seconds=1.0, scale=0.25, seed=3))
    for name, comp in (("lz4", CompressionType.LZ4), ("zstd", CompressionType.ZSTD)):
        (root / f"mcap-{name}").mkdir()
        paths[f"mcap-{name}"] = _recompress_mcap(paths["mcap-none"], root / f"mcap-{name}" / "episode.mcap", comp)
    # Messages as top-level records: the last one before a cut must not come back with part of its data.
    (root / "mcap-unchunked").mkdir()
    paths["mcap-unchunked"] = _recompress_mcap(paths["mcap-none"], root / "mcap-unchunked" / "episode.mcap",
                                               CompressionType.NONE, chunked=False)
    for name, bagfmt in (("lz4", BagWriter.CompressionFormat.LZ4), ("bz2", BagWriter.CompressionFormat.BZ2)):
        (root / f"bag-{name}").mkdir()
        paths[f"rosbag1-{name}"] = _recompress_bag(paths["rosbag1-none"], root / f"bag-{name}" / "episode.bag", bagfmt)
    return {k: (p, _raw(p)) for k, p in paths.items()}


def _cut(src: Path, dst_dir: Path, size: int) -> Path:
    dst_dir.mkdir(parents=True, exist_ok=True)
    dst = dst_dir / src.name
    with src.open("rb") as f:
        dst.write_bytes(f.read(size))
    return dst


def _check_readable(report: SalvageReport) -> list[Raw]:
    """The repaired file opens with tactool (every message deserialised) and says what the report says."""
    with open_log(report.repaired) as log:
        assert {t.name: t.count for t in log.topics() if t.count} == report.per_topic
        read = Counter(m.topic for m in log.messages())
    assert dict(read) == report.per_topic
    assert json.loads(json.dumps(report.to_dict()))["per_topic"] == report.per_topic
    return _raw(report.repaired)


@pytest.mark.parametrize("cut", CUTS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_cut_file_gives_back_its_complete_prefix(intact: dict[str, tuple[Path, list[Raw]]], tmp_path: Path,
                                                  variant: str, cut: str) -> None:
    path, full = intact[variant]
    assert not needs_salvage(path)
    size, chunks = path.stat().st_size, _chunk_ends(path)
    if cut == "chunk-end":
        if not chunks:
            pytest.skip("no chunks")
        at = chunks[1][0]
    else:
        at = size - 1 if cut == "last-byte" else int(size * float(cut[:-1]) / 100)
    damaged = _cut(path, tmp_path / "in", at)
    assert needs_salvage(damaged)

    report = salvage(damaged, tmp_path / "work")
    assert report.source == damaged and report.repaired.name == damaged.name
    assert report.repaired.parent == tmp_path / "work" and not needs_salvage(report.repaired)
    assert report.format == variant.split("-")[0] and report.file_size == at
    assert 0 < report.good_bytes <= at and str(at) in report.reason
    got = _check_readable(report)
    n = report.messages
    assert got == full[:n]  # exactly the first messages of the file, in file order
    assert report.per_topic == dict(Counter(topic for topic, _, _ in got))
    assert report.last_log_time_ns == max(t for _, t, _ in got)
    in_whole_chunks = sum(count for end, count in chunks if end <= at)
    assert n >= in_whole_chunks
    if variant in UNCOMPRESSED:  # every message whose bytes all precede the cut
        assert n == sum(end <= at for end in _message_ends(path, full))
    if cut == "chunk-end":
        assert n == in_whole_chunks == chunks[0][1] + chunks[1][1] and "between records" in report.reason
    if cut == "last-byte":
        assert n == len(full)
    if report.format == "rosbag1":
        with AnyReader([report.repaired]) as reader:
            assert sum(c.msgcount for c in reader.connections) == n


@pytest.mark.parametrize("variant", ["mcap-zstd", "rosbag1-none"])
def test_intact_file_is_copied_whole(intact: dict[str, tuple[Path, list[Raw]]], tmp_path: Path,
                                     variant: str) -> None:
    path, full = intact[variant]
    report = salvage(path, tmp_path)
    assert report.reason == "no damage found" and report.good_bytes == report.file_size
    assert _check_readable(report) == full


def test_unindexed_bag(intact: dict[str, tuple[Path, list[Raw]]], tmp_path: Path) -> None:
    """A recorder killed before closing leaves complete chunks and index_pos 0 in the bag header."""
    path, full = intact["rosbag1-lz4"]
    data = path.read_bytes()
    field = data.index(b"index_pos=") + len(b"index_pos=")
    index_pos = struct.unpack_from("<Q", data, field)[0]
    bag = tmp_path / "in" / path.name
    bag.parent.mkdir()
    bag.write_bytes(data[:field] + bytes(8) + data[field + 8:index_pos])
    assert needs_salvage(bag)
    with pytest.raises(SourceError), open_log(bag) as log:
        log.topics()
    report = salvage(bag, tmp_path / "work")
    assert report.reason.startswith("no index") and report.good_bytes == report.file_size == index_pos
    assert _check_readable(report) == full


@pytest.mark.parametrize("variant", ["mcap-none", "rosbag1-bz2"])
def test_damaged_whole_chunk_ends_the_salvage(intact: dict[str, tuple[Path, list[Raw]]], tmp_path: Path,
                                              variant: str) -> None:
    """A flipped byte in the second chunk (MCAP: its CRC; bz2: its block CRC): only the first chunk is kept."""
    path, full = intact[variant]
    chunks = _chunk_ends(path)
    data = bytearray(path.read_bytes())
    data[(chunks[0][0] + chunks[1][0]) // 2] ^= 0xFF
    bad = tmp_path / "in" / path.name
    bad.parent.mkdir()
    bad.write_bytes(bytes(data))
    report = salvage(bad, tmp_path / "work")
    assert report.reason.startswith("damaged chunk") and report.good_bytes < chunks[1][0]
    assert _check_readable(report) == full[:chunks[0][1]]


@pytest.mark.parametrize("name", ["x.mcap", "x.bag"])
def test_nothing_recoverable_raises(intact: dict[str, tuple[Path, list[Raw]]], tmp_path: Path, name: str) -> None:
    src = intact["mcap-none" if name.endswith(".mcap") else "rosbag1-none"][0].read_bytes()
    work = tmp_path / "work"
    bad = tmp_path / name
    bad.write_bytes(b"")
    assert not needs_salvage(bad)
    with pytest.raises(SourceError, match=rf"{re.escape(name)}: empty file"):
        salvage(bad, work)
    # Inside the header record; then inside the first chunk, after its schemas/connections, before any message.
    first = 300 if name.endswith(".mcap") else 4096 + 13 + 300
    for size, why in ((20, "inside the"), (first, "no message is complete")):
        bad.write_bytes(src[:size])
        assert needs_salvage(bad)
        with pytest.raises(SourceError, match=rf"{re.escape(name)}: .*{why}"):
            salvage(bad, work)
    assert not any(work.iterdir())  # no half-written output is left behind
    bad.write_bytes(b"not a log at all")
    assert not needs_salvage(bad)
    with pytest.raises(SourceError, match=rf"{re.escape(name)}: not an MCAP file"):
        salvage(bad, work)


def test_refuses_to_overwrite_the_source(intact: dict[str, tuple[Path, list[Raw]]], tmp_path: Path) -> None:
    path = _cut(intact["mcap-none"][0], tmp_path, 100_000)
    with pytest.raises(SourceError, match="overwrite"):
        salvage(path, tmp_path)


@pytest.mark.skipif(not FIXTURES.is_dir(), reason=f"{FIXTURES} not present")
@pytest.mark.parametrize(("name", "messages", "why"), [
    ("test_truncated.bag", 3, "inside a chunk record"),
    ("test_unindexed.bag", 14, "no index"),
    ("test_sample_truncated.mcap", 14, "inside a message index record"),
])
def test_refdata_damaged_files(tmp_path: Path, name: str, messages: int, why: str) -> None:
    path = FIXTURES / name
    assert needs_salvage(path)
    assert not needs_salvage(FIXTURES / ("test_sample" + path.suffix))
    report = salvage(path, tmp_path)
    assert report.messages == messages and why in report.reason
    _check_readable(report)
    if path.suffix == ".bag":
        with AnyReader([report.repaired]) as reader:
            assert sum(c.msgcount for c in reader.connections) == messages


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["mcap", "rosbag1"])
def test_convert_salvage(tmp_path: Path, fmt: str) -> None:
    """Without --salvage a truncated log is rejected with a hint; with it, its complete part becomes an episode
    whose metadata says what was cut, and the intact log beside it converts as usual."""
    from tactool.convert import ConvertOptions, convert

    logs = write_logs(tmp_path / "logs", SynthConfig(format=fmt, episodes=2, seconds=2.0, scale=0.25, seed=3))
    whole = len(_raw(logs[1]))
    data = logs[1].read_bytes()
    logs[1].write_bytes(data[: int(len(data) * 0.7)])
    res = convert(logs, tmp_path / "plain", ConvertOptions())
    assert len(res.episodes) == 1 and len(res.rejected) == 1
    assert str(logs[1]) in res.rejected[0]["error"] and "--salvage" in res.rejected[0]["error"]

    res = convert(logs, tmp_path / "ds", ConvertOptions(salvage=True))
    assert res.rejected == [] and len(res.episodes) == 2
    assert "salvaged" not in res.episodes[0]
    cut = res.episodes[1]["salvaged"]
    assert 0 < cut["messages"] < whole and cut["file_size"] == len(data) * 7 // 10 and cut["reason"]
    assert res.episodes[1]["source"]["path"] == str(logs[1])
    assert any(n.startswith("salvaged: ") for n in res.episodes[1]["notes"])
    assert 0 < res.episodes[1]["length"] < res.episodes[0]["length"] + 5
    manifest = json.loads((tmp_path / "ds/meta/tactool/manifest.json").read_text())
    from tactool.files import sha256_of

    assert manifest["sources"][1]["sha256"] == sha256_of(logs[1])[1]  # the damaged log's own hash
    assert not list(tmp_path.glob(".*tactool-partial"))
    import jsonschema

    jsonschema.validate(manifest, schema("manifest"))
    for f in sorted((tmp_path / "ds/meta/tactool/episodes").glob("*.json")):
        jsonschema.validate(json.loads(f.read_text()), schema("episode"))
