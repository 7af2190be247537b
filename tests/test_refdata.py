"""Real third-party logs (../shared/refdata): each one opens, or fails with a TactoolError naming the file.

Skipped when the shared folder is absent (set TACTOOL_SHARED to point elsewhere).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import pytest

from tactool.decode import decode_image, decode_lowdim, image_meta, is_image_type, lowdim_kind
from tactool.errors import SourceError, TactoolError
from tactool.inspect_log import inspect_log
from tactool.sources import find_logs, open_log

SHARED = Path(os.environ.get("TACTOOL_SHARED", Path(__file__).resolve().parents[2] / "shared"))
REFDATA = SHARED / "refdata"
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
            except ValueError:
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
