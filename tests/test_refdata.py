"""Real third-party logs (../shared/refdata): each one opens, or fails with a TactoolError naming the file.

Skipped when the shared folder is absent (set TACTOOL_SHARED to point elsewhere).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from tactool.decode import decode_image, decode_lowdim, image_meta, is_image_type, lowdim_kind
from tactool.errors import MessageError, SourceError, TactoolError
from tactool.inspect_log import inspect_log
from tactool.sources import find_logs, open_log
from tactool.sources.mcap import McapSource
from tests.helpers import REFDATA

pytestmark = pytest.mark.skipif(not REFDATA.is_dir(), reason=f"{REFDATA} not present")

LOG_DIRS = ("ros1_", "ros2_", "plotjuggler")


def _logs() -> list[Path]:
    if not REFDATA.is_dir():
        return []
    roots = [p for p in sorted(REFDATA.iterdir()) if p.name.startswith(LOG_DIRS)]
    logs = find_logs(roots)
    # The storage files of rosbag2 folders are readable on their own too (bare .db3, plain MCAP).
    storage = sorted(p for r in roots for p in r.rglob("*") if p.suffix in (".db3", ".mcap")
                     and (p.parent / "metadata.yaml").is_file())
    return logs + storage


def _id(p: Path) -> str:
    return str(p.relative_to(REFDATA))


# Files that are damaged or use what rosbags cannot parse; they must fail cleanly, never crash.
MUST_FAIL = {
    "ros1_rosbagjs/fixtures/empty-file.bag": "empty file",
    "ros1_tiryoh/e2e/fixtures/test_truncated.bag": "rosbag reindex",
    "ros1_tiryoh/e2e/fixtures/test_unindexed.bag": "rosbag reindex",
    "ros1_webviz/packages/webviz-core/src/dataSources/bag/invalid.bag": "index is damaged",
    "ros1_webviz/packages/webviz-core/public/fixtures/bag-with-empty-message-definition.bag": "definition",
    "ros1_tiryoh/e2e/fixtures/test_sample_truncated.mcap": "truncated",
    "ros2_rosbag2/rosbag2_tests/resources/mcap/wrong_rmw_test": "wrong_format",
}
# Known-good logs with their advertised message totals (QoS-mismatch bags included: read all the same).
MUST_READ = {
    "ros1_rosbagjs/fixtures/example-lz4.bag": 8647,
    "ros1_rosbagjs/fixtures/example-unsorted-chunks.bag": 3,
    "ros1_kuka_jointstate/data/test.bag": 4101,
    "ros2_rosbag2/rosbag2_py/test/resources/mcap/talker": 20,
    "ros2_rosbag2/rosbag2_py/test/resources/mcap/convert_a": 150,
    "ros2_rosbag2/rosbag2_py/test/resources/sqlite3/wbag": 6074,
    "ros2_rosbag2js/examples/sample.db3": 5,
    "ros2_rosbags_rs/tests/test_bags/test_bag_mcap": 188,
}


def _read_all(path: Path) -> int:
    """Reads and decodes every message tactool has a decoder for; returns how many were read."""
    n = 0
    with open_log(path) as src:
        for m in src.messages():
            n += 1
            try:
                if is_image_type(m.msgtype):
                    image_meta(m.msgtype, m.msg)
                    decode_image(m.msgtype, m.msg)
                elif lowdim_kind(m.msgtype):
                    decode_lowdim(m.msgtype, m.msg)
            except MessageError:
                pass  # e.g. an encoding tactool does not support: the converter reports it with file/topic
    return n


@pytest.mark.parametrize("path", _logs(), ids=_id)
def test_refdata_log_opens_or_fails_cleanly(path: Path) -> None:
    rel = _id(path)
    try:
        report = inspect_log(path)
    except TactoolError as err:
        assert path.name in str(err), err
        assert rel not in MUST_READ, err
        if rel in MUST_FAIL:
            assert MUST_FAIL[rel] in str(err)
        return
    assert rel not in MUST_FAIL, f"expected a failure for {rel}"
    json.dumps(report)
    assert isinstance(report["topics"], list)
    assert all(t["count"] >= 0 and t["msgtype"] is not None for t in report["topics"])
    try:
        n = _read_all(path)
    except SourceError as err:
        assert path.name in str(err) or str(path) in str(err), err
        assert rel not in MUST_READ, err
        return
    assert n == report["message_count"]
    if rel in MUST_READ:
        assert n == MUST_READ[rel]


def _expected_counts(json_path: Path) -> dict[str, int]:
    records = json.loads(json_path.read_text())["records"]
    topics: dict[str, str] = {}
    counts: Counter[str] = Counter()
    for rec in records:
        fields = dict(rec["fields"])
        if rec["type"] == "Channel":
            topics[fields["id"]] = fields["topic"]
        elif rec["type"] == "Message":
            counts[topics[fields["channel_id"]]] += 1
    return {t: counts.get(t, 0) for t in topics.values()}


def test_mcap_conformance_counts() -> None:
    files = sorted((REFDATA / "mcap_conformance").rglob("*.mcap"))
    assert len(files) == 416
    for path in files:
        with open_log(path) as src:
            got = {t.name: t.count for t in src.topics()}
            assert got == _expected_counts(path.with_suffix(".json")), path.name
            try:
                read = Counter(m.topic for m in src.messages())
            except SourceError as err:  # the conformance encodings ("a", schema "c") are not ROS
                assert path.name in str(err) and "not supported" in str(err)
            else:
                assert read == Counter({k: v for k, v in got.items() if v})


def _conformance_expected(json_path: Path) -> tuple[dict[int, tuple[Any, ...]], dict[int, tuple[Any, ...]],
                                                    list[tuple[Any, ...]]]:
    """({schema id: (name, encoding, data)}, {channel id: (topic, message encoding, schema id, metadata)},
    messages as (channel id, topic, message encoding, schema name, schema encoding, sequence, log time, publish
    time, data)) from a conformance listing. Numbers are strings and byte fields lists of strings there."""
    schemas: dict[int, tuple[Any, ...]] = {}
    channels: dict[int, tuple[Any, ...]] = {}
    messages: list[tuple[Any, ...]] = []
    for rec in json.loads(json_path.read_text())["records"]:
        f = dict(rec["fields"])
        if rec["type"] == "Schema":
            entry: tuple[Any, ...] = (f["name"], f["encoding"], bytes(int(b) for b in f["data"]))
            # The summary repeats schemas and channels ("rsh", "rch"); a repeat must be identical.
            assert schemas.setdefault(int(f["id"]), entry) == entry, json_path.name
        elif rec["type"] == "Channel":
            entry = (f["topic"], f["message_encoding"], int(f["schema_id"]), dict(f["metadata"]))
            assert channels.setdefault(int(f["id"]), entry) == entry, json_path.name
        elif rec["type"] == "Message":
            cid = int(f["channel_id"])
            topic, enc, sid, _ = channels[cid]
            name, senc = (schemas[sid][0], schemas[sid][1]) if sid else (None, None)
            messages.append((cid, topic, enc, name, senc, int(f["sequence"]), int(f["log_time"]),
                             int(f["publish_time"]), bytes(int(b) for b in f["data"])))
    return schemas, channels, messages


def _first_difference(got: list[tuple[Any, ...]], want: list[tuple[Any, ...]]) -> str:
    for i, (a, b) in enumerate(zip(got, want, strict=False)):
        if a != b:
            return f"message {i}: read {a}, expected {b}"
    return f"read {len(got)} messages, expected {len(want)}"


def test_mcap_conformance_records() -> None:
    """Every schema, channel and message of each conformance file, as tactool reads it, against its listing.

    The listing gives records in file order (chunk contents in place). tactool yields messages in log-time
    order with ties in file order, by the indexed reader or the stream fallback alike, so the expected sequence
    is the listing's messages stably sorted by log time; comparing sequences (not sets) checks that order too
    (TenMessages is written out of log-time order with a tie).
    """
    files = sorted((REFDATA / "mcap_conformance").rglob("*.mcap"))
    assert len(files) == 416
    paths: Counter[str] = Counter()
    for path in files:
        rel = path.relative_to(REFDATA)
        schemas, channels, messages = _conformance_expected(path.with_suffix(".json"))
        with McapSource(path) as src:
            got_schemas = {i: (s.name, s.encoding, bytes(s.data)) for i, s in src.schemas().items()}
            got_channels = {i: (c.topic, c.message_encoding, c.schema_id, dict(c.metadata))
                            for i, c in src.channels().items()}
            got = [(m.channel_id, m.topic, m.message_encoding, m.schema_name, m.schema_encoding, m.sequence,
                    m.log_time_ns, m.publish_time_ns, bytes(m.data), m.index) for m in src.raw_messages()]
            paths["stream" if any("read as a stream" in n for n in src.notes) else "index"] += 1
        assert got_schemas == schemas, f"{rel}: schemas {got_schemas}, expected {schemas}"
        assert got_channels == channels, f"{rel}: channels {got_channels}, expected {channels}"
        per_topic: Counter[object] = Counter()
        want = []
        for m in sorted(messages, key=lambda m: m[6]):  # stable: ties keep file order
            want.append((*m, per_topic[m[1]]))  # and each message's index within its topic
            per_topic[m[1]] += 1
        assert got == want, f"{rel}: {_first_difference(got, want)}"
    assert paths["index"] and paths["stream"], paths  # both reading paths were checked (36 and 380 files today)
