"""A corpus of bad input, generated here: each bad log is rejected with one line that names the file (and the
topic, message index, time where they apply), the good logs of the same run still convert, the exit status
is non-zero, and nothing partial is left behind. Two corpora: folder-format logs broken in their content, and
MCAP / ROS1 / ROS2 containers broken as files."""

from __future__ import annotations

import dataclasses
import json
import shutil
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

from tactool.core.episode import STATE_NAMES
from tactool.dataset.lerobot_compat import open_dataset
from tactool.synth import SynthConfig, write_logs
from tests.helpers import imread, run_tactool


def _png_header(width: int, height: int) -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def _nan_state(ep: Path) -> None:
    df = pd.read_parquet(ep / "robot_state.parquet")
    df.loc[5, "q_3"] = np.nan
    df.to_parquet(ep / "robot_state.parquet")


def _size_change(ep: Path) -> None:
    f = ep / "tactile_left" / "000010.png"
    img = imread(f)
    cv2.imwrite(str(f), cv2.resize(img, (img.shape[1] * 2, img.shape[0])))


def _time_jump_back(ep: Path) -> None:
    f = ep / "wrist" / "timestamps.csv"
    t = pd.read_csv(f)
    t.loc[10, ["timestamp_ns", "header_ns"]] -= 10**9
    t.to_csv(f, index=False)


def _no_robot_state(ep: Path) -> None:
    (ep / "robot_state.parquet").unlink()


def _single_message(ep: Path) -> None:
    d = ep / "tactile_left"
    pd.read_csv(d / "timestamps.csv").iloc[:1].to_csv(d / "timestamps.csv", index=False)
    for f in sorted(d.glob("*.png"))[1:]:
        f.unlink()


def _absurd_header(ep: Path) -> None:
    (ep / "third_person" / "000000.png").write_bytes(_png_header(100_000, 100_000))


def _empty_image(ep: Path) -> None:
    (ep / "wrist" / "000003.png").write_bytes(b"")


def _task_not_utf8(ep: Path) -> None:
    (ep / "episode.json").write_bytes(b'{"task": "peel \xff\xfe the cucumber"}')


def _edit_stamps(ep: Path, stream: str, edit: Callable[[pd.DataFrame], None]) -> None:
    f = ep / stream / "timestamps.csv"
    t = pd.read_csv(f)
    edit(t)
    t.to_csv(f, index=False)


def _swap_rows(cols: list[str]) -> Callable[[pd.DataFrame], None]:
    def edit(t: pd.DataFrame) -> None:
        t.loc[[10, 11], cols] = t.loc[[11, 10], cols].to_numpy()
    return edit


def _rows_swapped(ep: Path) -> None:
    # Folder rows follow the file names: rows out of time order cannot say which of names and times is wrong.
    _edit_stamps(ep, "wrist", _swap_rows(["timestamp_ns", "header_ns"]))


def _not_an_image(ep: Path) -> None:
    (ep / "wrist" / "000004.png").write_bytes(b"BM" + bytes(64))  # a BMP under a .png name


def _nan_pose(ep: Path) -> None:
    df = pd.read_parquet(ep / "robot_state.parquet")
    df.loc[5, "ee_03"] = np.nan
    df.to_parquet(ep / "robot_state.parquet")


def _inf_gripper(ep: Path) -> None:
    df = pd.read_parquet(ep / "robot_state.parquet")
    df.loc[6, "gripper_width"] = np.inf
    df.to_parquet(ep / "robot_state.parquet")


def _nan_spacemouse(ep: Path) -> None:
    df = pd.read_csv(ep / "spacemouse.csv")
    df.loc[4, "x"] = np.nan
    df.to_csv(ep / "spacemouse.csv", index=False)


def _odd_stamps(ep: Path) -> None:
    """Stamp oddities that lose nothing, one per stream: each is converted and recorded in the metadata."""
    def unset(t: pd.DataFrame) -> None:
        t["header_ns"] = 0  # a driver that leaves header.stamp at 0

    def far(t: pd.DataFrame) -> None:
        t.loc[7, "header_ns"] += 3600 * 10**9  # one stamp an hour off: a clock jump

    def repeated(t: pd.DataFrame) -> None:
        t.loc[10, ["timestamp_ns", "header_ns"]] = t.loc[9, ["timestamp_ns", "header_ns"]].to_numpy()

    _edit_stamps(ep, "tactile_right", unset)
    _edit_stamps(ep, "third_person", far)
    _edit_stamps(ep, "wrist", repeated)
    _edit_stamps(ep, "tactile_left", _swap_rows(["header_ns"]))  # device stamps out of order, log times not


# case -> (how the log is broken, what the one error line must say besides the log's path)
BAD: dict[str, tuple[Callable[[Path], None], list[str]]] = {
    "nan_proprioception": (_nan_state, ["topic robot_state", "message 5", "t=", "NaN/inf"]),
    "image_size_changes": (_size_change, ["topic tactile_left", "message 10", "mid-episode"]),
    "timestamps_jump_back": (_time_jump_back, ["wrist/timestamps.csv", "row 10", "time order"]),
    "required_role_missing": (_no_robot_state, ["no robot state", "--mapping"]),
    "single_message_topic": (_single_message, ["topic tactile_left", "only 1 message"]),
    "absurd_image_header": (_absurd_header, ["topic third_person", "message 0", "100000x100000"]),
    "empty_image_file": (_empty_image, ["topic wrist", "message 3", "unreadable"]),
    "task_not_utf8": (_task_not_utf8, ["episode.json", "utf-8"]),
    "timestamps_out_of_order": (_rows_swapped, ["wrist/timestamps.csv", "row 11", "time order"]),
    "unknown_image_type": (_not_an_image, ["topic wrist", "message 4", "000004.png is neither PNG nor JPEG"]),
    "nan_ee_pose": (_nan_pose, ["topic robot_state", "message 5", "t=", "NaN/inf end-effector pose"]),
    "inf_gripper_width": (_inf_gripper, ["topic robot_state", "message 6", "t=", "gripper width is NaN/inf"]),
    "nan_spacemouse": (_nan_spacemouse, ["spacemouse.csv", "row 4", "t=", "NaN/inf SpaceMouse"]),
}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path], list[Path]]:
    """Folder-format logs: two good ones, one broken log per case, and two whose oddities are recoverable."""
    root = tmp_path_factory.mktemp("corpus")
    n = len(BAD) + 4
    logs = write_logs(root / "logs", SynthConfig(format="folder", episodes=n, seconds=1.5, scale=0.1, seed=9))
    bad = {}
    for (name, (breaker, _)), log in zip(BAD.items(), logs[2:], strict=False):
        breaker(log)
        bad[name] = log
    odd, escape = logs[-2], logs[-1]
    _odd_stamps(odd)
    (escape / "episode.json").write_text(json.dumps({"task": "../../../escaped"}))  # a task is text, not a path
    return root, bad, [logs[0], logs[1], odd, escape]


def _convert_rejecting(root: Path, bad: dict[str, Path], parts: dict[str, list[str]]
                       ) -> tuple[dict[str, Any], dict[Path, str]]:
    """One `tactool convert` over root/logs into root/ds: exit 3 (some logs rejected), no traceback, each bad log
    rejected in one line that names it and holds its parts."""
    p = run_tactool("convert", str(root / "logs"), "--out", str(root / "ds"), "--json", "--quiet")
    assert p.returncode == 3, p.stderr
    assert "Traceback" not in p.stderr
    res = json.loads(p.stdout)
    rejected = {Path(r["path"]): r["error"] for r in res["rejected"]}
    assert set(rejected) == set(bad.values())
    for name, log in bad.items():
        msg = rejected[log]
        assert "\n" not in msg and str(log) in msg, (name, msg)
        for part in parts[name]:
            assert part in msg, (name, part, msg)
    return res, rejected


@pytest.mark.slow
def test_each_bad_log_is_rejected_in_one_line(corpus: tuple[Path, dict[str, Path], list[Path]]) -> None:
    root, bad, good = corpus
    out = root / "ds"
    res, _ = _convert_rejecting(root, bad, {k: v[1] for k, v in BAD.items()})
    # the good logs (and the recoverable ones) are all there, whole, loadable by lerobot
    assert res["episodes"] == len(good)
    ds = open_dataset(out)
    assert ds.meta.total_episodes == len(good)
    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    assert [Path(s["path"]) for s in man["sources"]] == sorted(good)
    assert len(man["rejected"]) == len(bad)
    metas = [json.loads(f.read_text()) for f in sorted((out / "meta" / "tactool" / "episodes").glob("*.json"))]
    odd = next(m for m in metas if m["source"]["path"] == str(good[2]))["streams"]
    # unset or insane header stamps: that stream uses log time, and says why
    assert odd["tactile_right"]["stamps"] == "log"
    assert odd["tactile_right"]["stamps_reason"].endswith(" header stamps unset")
    assert odd["third_person"]["stamps"] == "log"
    assert odd["third_person"]["stamps_reason"] == "1 header stamps > 500 ms from log time"
    # a repeated stamp and device stamps out of order: the header stamps stay in use, and are counted
    assert (odd["wrist"]["stamps"], odd["wrist"]["same_time"], odd["wrist"]["out_of_order"]) == ("header", 1, 0)
    assert (odd["tactile_left"]["stamps"], odd["tactile_left"]["out_of_order"]) == ("header", 1)
    assert all(s["same_time"] == 0 for r, s in odd.items() if r != "wrist")
    assert any(m["task"] == "../../../escaped" for m in metas)
    # the folder format's gripper_width column reaches the state (the synthetic gripper starts open, 8 cm)
    assert all("gripper_width from the robot state" in m["notes"] for m in metas)
    state = np.stack(pd.concat(pd.read_parquet(f) for f in sorted((out / "data").rglob("*.parquet")))
                     ["observation.state"].to_numpy())
    assert np.isfinite(state).all() and state[:, STATE_NAMES.index("gripper_width")].max() > 0.07
    assert not (root / "escaped").exists() and not (root.parent / "escaped").exists()
    assert not list(root.glob(".*tactool-partial"))  # no staging left behind


# --- containers: MCAP, ROS1 and ROS2 logs broken as files -----------------------------------------------------

Maker = Callable[[dict[str, Path], Path], None]  # (the intact logs by format, the broken log to create)
SALVAGE = "(--salvage converts its complete part)"


def _cut(fmt: str, fraction: float) -> Maker:
    def make(base: dict[str, Path], dst: Path) -> None:
        data = base[fmt].read_bytes()
        dst.write_bytes(data[: int(len(data) * fraction)])
    return make


def _flip_in_second_chunk(base: dict[str, Path], dst: Path) -> None:
    data = bytearray(base["mcap"].read_bytes())
    pos, chunks = 8, []  # after the magic: records are opcode (1 byte), length (8 bytes), body
    while data[pos] != 0x02:  # up to the footer
        length = struct.unpack_from("<Q", data, pos + 1)[0]
        if data[pos] == 0x06:
            chunks.append((pos + 9, length))
        pos += 9 + length
    start, length = chunks[1]
    data[start + length // 2] ^= 0xFF
    dst.write_bytes(bytes(data))


def _unindexed(base: dict[str, Path], dst: Path) -> None:
    """A recorder killed before closing: complete chunks, index_pos 0 in the bag header, no index."""
    data = base["rosbag1"].read_bytes()
    field = data.index(b"index_pos=") + len(b"index_pos=")
    index_pos = struct.unpack_from("<Q", data, field)[0]
    dst.write_bytes(data[:field] + bytes(8) + data[field + 8:index_pos])


def _empty(base: dict[str, Path], dst: Path) -> None:
    dst.write_bytes(b"")


def _no_messages_ros1(base: dict[str, Path], dst: Path) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    with Writer(dst) as w:
        w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=get_typestore(Stores.ROS1_NOETIC))


def _no_messages_ros2(base: dict[str, Path], dst: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    with Writer(dst, version=9) as w:
        w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=get_typestore(Stores.ROS2_HUMBLE))


def _db3(edit: Callable[[bytes], bytes]) -> Maker:
    def make(base: dict[str, Path], dst: Path) -> None:
        shutil.copytree(base["rosbag2-sqlite3"], dst)
        (db,) = dst.glob("*.db3")
        db.write_bytes(edit(db.read_bytes()))
    return make


def _metadata(edit: Callable[[dict[str, Any]], None]) -> Maker:
    def make(base: dict[str, Path], dst: Path) -> None:
        shutil.copytree(base["rosbag2-sqlite3"], dst)
        meta = yaml.safe_load((dst / "metadata.yaml").read_text())
        edit(meta["rosbag2_bagfile_information"])
        (dst / "metadata.yaml").write_text(yaml.safe_dump(meta))
    return make


def _inflate_count(info: dict[str, Any]) -> None:
    info["topics_with_message_count"][0]["message_count"] += 5


def _other_qos(info: dict[str, Any]) -> None:
    """QoS the recorder never used: rosbags alone would match no connection and yield nothing."""
    zero = {"sec": 0, "nsec": 0}
    for t in info["topics_with_message_count"]:
        t["topic_metadata"]["offered_qos_profiles"] = [{
            "history": 3, "depth": 0, "reliability": 1, "durability": 2, "deadline": zero, "lifespan": zero,
            "liveliness": 1, "liveliness_lease_duration": zero, "avoid_ros_namespace_conventions": False}]


def _tactile_encoding(first: int, encoding: str) -> Maker:
    """The MCAP log again, its left tactile images from message `first` on declaring `encoding`."""
    def make(base: dict[str, Path], dst: Path) -> None:
        from mcap.reader import make_reader
        from mcap.writer import Writer
        from rosbags.typesys import Stores, get_typestore

        ts = get_typestore(Stores.ROS2_HUMBLE)
        with base["mcap"].open("rb") as f, dst.open("wb") as out:
            reader = make_reader(f)
            w = Writer(out)
            w.start(profile=reader.get_header().profile, library="test")
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            k = 0
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                assert schema is not None
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                              schemas[schema.id])
                data = msg.data
                if channel.topic == "/xense/left/rectify":
                    if k >= first:
                        image: Any = ts.deserialize_cdr(data, schema.name)  # a dataclass of the message type
                        img = dataclasses.replace(image, encoding=encoding)
                        data = bytes(ts.serialize_cdr(img, schema.name))
                    k += 1
                w.add_message(channels[channel.id], log_time=msg.log_time, data=data,
                              publish_time=msg.publish_time, sequence=msg.sequence)
            w.finish()
    return make


# log name -> (how it is made, what its one error line must say besides its path)
CONTAINERS: dict[str, tuple[Maker, list[str]]] = {
    "cut_early.bag": (_cut("rosbag1", 0.02), ["truncated", "index", SALVAGE]),
    "cut_middle.bag": (_cut("rosbag1", 0.5), ["truncated", "index", SALVAGE]),
    "cut_late.bag": (_cut("rosbag1", 0.9), ["truncated", "index", SALVAGE]),
    "cut_in_index.bag": (_cut("rosbag1", 0.9995), ["index is damaged", SALVAGE]),
    "unindexed.bag": (_unindexed, ["no index", SALVAGE]),
    "empty.bag": (_empty, ["empty file"]),
    "no_messages.bag": (_no_messages_ros1, ["topic /joint_states", "no messages"]),
    "cut_early.mcap": (_cut("mcap", 0.02), ["truncated", SALVAGE]),
    "cut_middle.mcap": (_cut("mcap", 0.5), ["truncated", SALVAGE]),
    "cut_late.mcap": (_cut("mcap", 0.9), ["truncated", SALVAGE]),
    "cut_in_summary.mcap": (_cut("mcap", 0.9995), ["truncated", SALVAGE]),
    "flipped_byte.mcap": (_flip_in_second_chunk, ["t=", "damaged data after", "crc validation failed"]),
    "empty.mcap": (_empty, ["empty file"]),
    "unknown_encoding.mcap": (_tactile_encoding(0, "bayer_xyz16"),
                              ["topic /xense/left/rectify", "message 0", "unsupported image encoding 'bayer_xyz16'"]),
    "encoding_changes.mcap": (_tactile_encoding(10, "rgb8"),
                              ["topic /xense/left/rectify", "message 10", "bgr8 to 40x70 rgb8 mid-episode"]),
    "cut_db3": (_db3(lambda b: b[: len(b) // 2]), ["truncated database"]),
    "damaged_db3": (_db3(lambda b: b[: len(b) // 2] + bytes(16384) + b[len(b) // 2 + 16384:]), ["malformed"]),
    "no_messages_ros2": (_no_messages_ros2, ["topic /joint_states", "no messages"]),
    "counts_disagree": (_metadata(_inflate_count), ["topic /", "but the bag advertises", "disagree"]),
}


@pytest.fixture(scope="module")
def containers(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path], list[Path]]:
    """Broken MCAP/ROS1/ROS2 logs made from intact ones, beside three that convert: an MCAP file, a ROS1 bag
    and a ROS2 bag whose metadata.yaml QoS differs from its storage's."""
    root = tmp_path_factory.mktemp("containers")
    cfg = SynthConfig(episodes=1, seconds=1.5, scale=0.1, seed=4)
    base = {f: write_logs(root / "intact" / f, dataclasses.replace(cfg, format=f))[0]
            for f in ("mcap", "rosbag1", "rosbag2-sqlite3")}
    logs = root / "logs"
    logs.mkdir()
    bad = {}
    for name, (make, _) in CONTAINERS.items():
        make(base, logs / name)
        bad[name] = logs / name
    good = [logs / "good.mcap", logs / "good.bag", logs / "other_qos"]
    shutil.copyfile(base["mcap"], good[0])
    shutil.copyfile(base["rosbag1"], good[1])
    _metadata(_other_qos)(base, good[2])
    return root, bad, good


@pytest.mark.slow
def test_each_broken_container_is_rejected_in_one_line(
        containers: tuple[Path, dict[str, Path], list[Path]]) -> None:
    root, bad, good = containers
    out = root / "ds"
    res, rejected = _convert_rejecting(root, bad, {k: v[1] for k, v in CONTAINERS.items()})
    for name, log in bad.items():
        msg = rejected[log]
        if SALVAGE not in CONTAINERS[name][1]:
            assert "--salvage" not in msg, (name, msg)  # only where salvage can help
    assert res["episodes"] == len(good)
    assert open_dataset(out).meta.total_episodes == len(good)
    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    assert [Path(s["path"]) for s in man["sources"]] == sorted(good)  # nothing of the broken logs
    assert {Path(r["path"]) for r in man["rejected"]} == set(bad.values())
    metas = [json.loads(f.read_text()) for f in sorted((out / "meta" / "tactool" / "episodes").glob("*.json"))]
    qos = next(m for m in metas if m["source"]["path"] == str(good[2]))
    assert any("metadata.yaml QoS differs from the storage file's" in n for n in qos["notes"])
    assert not list(root.glob(".*tactool-partial"))


@pytest.mark.slow
def test_all_bad_exits_nonzero_and_writes_nothing(corpus: tuple[Path, dict[str, Path], list[Path]],
                                                  containers: tuple[Path, dict[str, Path], list[Path]],
                                                  tmp_path: Path) -> None:
    bad = [*corpus[1].values(), *containers[1].values()]
    out = tmp_path / "ds"
    p = run_tactool("convert", *map(str, bad), "--out", str(out), "--quiet")
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert not out.exists() and not list(tmp_path.glob(".*"))
    assert p.stderr.count("rejected ") == len(bad)


def test_invalid_mapping_file_stops_before_any_log(containers: tuple[Path, dict[str, Path], list[Path]],
                                                   tmp_path: Path) -> None:
    """Checked before any log is read: a misspelt top-level key (a misspelt role: tests/test_cli.py)."""
    mapping = tmp_path / "rig.yaml"
    mapping.write_text("version: 1\nrolse:\n  wrist: /camera_wrist/color/image_raw\n")
    out = tmp_path / "ds"
    p = run_tactool("convert", *map(str, containers[2]), "--out", str(out), "--mapping", str(mapping), "--json",
                    "--quiet")
    assert p.returncode == 1 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and str(mapping) in lines[0], p.stderr
    assert "unknown key 'rolse'; did you mean 'roles'?" in lines[0]
    assert not out.exists() and not list(tmp_path.glob(".*"))
