"""Every container format, written here with the real writers, read back through tactool's sources."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from tactool.decode import decode_image, decode_lowdim, header_stamp_ns, image_meta, is_image_type
from tactool.decode.msgdefs import custom_types
from tactool.decode.types import JointSample, JoySample, RobotSample, TwistSample
from tactool.errors import SourceError
from tactool.sources import detect_format, find_logs, open_log

T0 = 1_700_000_000_000_000_000
N = 4  # messages per topic
W, H = 8, 6
EE = np.array([[1.0, 0, 0, 0.4], [0, -1.0, 0, 0.1], [0, 0, -1.0, 0.3], [0, 0, 0, 1.0]])


def _store(ros: str) -> Typestore:
    ts = get_typestore(Stores.ROS1_NOETIC if ros == "ros1" else Stores.ROS2_HUMBLE)
    ts.register(custom_types(ros))
    return ts


STORES = {"ros1": _store("ros1"), "ros2": _store("ros2")}
_NP = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int8": np.int8, "int32": np.int32,
       "uint32": np.uint32, "int16": np.int16, "uint16": np.uint16, "int64": np.int64, "uint64": np.uint64,
       "bool": np.bool_, "byte": np.uint8, "char": np.uint8}


def build(ts: Typestore, typename: str, **values: Any) -> Any:
    """A message with every field zero/empty except `values`."""
    kwargs: dict[str, Any] = {}
    fields: Any = ts.fielddefs[typename][1]  # (name, (node type, spec)); the spec's shape depends on the node
    for fname, (node, spec) in fields:
        if fname in values:
            kwargs[fname] = values[fname]
        elif node == Nodetype.BASE:
            kwargs[fname] = "" if spec[0] == "string" else 0
        elif node == Nodetype.NAME:
            kwargs[fname] = build(ts, spec)
        else:
            (inner, isp), n = spec
            if inner == Nodetype.BASE and isp[0] != "string":
                kwargs[fname] = np.zeros(n if node == Nodetype.ARRAY else 0, dtype=_NP[isp[0]])
            else:
                kwargs[fname] = [build(ts, isp) for _ in range(n)] if node == Nodetype.ARRAY else []
    return ts.types[typename](**kwargs)


def frame(k: int) -> np.ndarray:
    """A frame that survives JPEG: two flat halves whose colours depend on k."""
    img = np.zeros((H * 2, W * 2, 3), np.uint8)
    img[:, :W] = (40 + 30 * k, 200 - 20 * k, 90)
    img[:, W:] = (10, 60 + 25 * k, 230 - 15 * k)
    return img


def q_of(k: int) -> np.ndarray:
    return np.linspace(-1.0, 1.0, 7) + 0.01 * k


def messages(ros: str) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, log time, message) for a small teleop episode, in time order."""
    ts = STORES[ros]
    out: list[tuple[str, str, int, Any]] = []
    ee_name = "O_T_EE" if ros == "ros1" else "o_t_ee"
    for k in range(N):
        t = T0 + k * 33_333_333
        stamp = build(ts, "builtin_interfaces/msg/Time", sec=t // 10**9, nanosec=t % 10**9)
        hdr = build(ts, "std_msgs/msg/Header", stamp=stamp, frame_id="f")
        img = frame(k)
        step = img.shape[1] * 3 + 4  # row padding
        padded = np.zeros((img.shape[0], step), np.uint8)
        padded[:, : img.shape[1] * 3] = img.reshape(img.shape[0], -1)
        out.append(("/camera/color/image_raw", "sensor_msgs/msg/Image", t, build(
            ts, "sensor_msgs/msg/Image", header=hdr, height=img.shape[0], width=img.shape[1], encoding="rgb8",
            step=step, data=padded.reshape(-1))))
        bgr = np.ascontiguousarray(img[..., ::-1])
        out.append(("/xense_left/image_rect", "sensor_msgs/msg/Image", t + 1, build(
            ts, "sensor_msgs/msg/Image", header=hdr, height=img.shape[0], width=img.shape[1], encoding="bgr8",
            step=img.shape[1] * 3, data=bgr.reshape(-1))))
        _, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        out.append(("/wrist_cam/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t + 2, build(
            ts, "sensor_msgs/msg/CompressedImage", header=hdr, format="rgb8; jpeg compressed bgr8",
            data=jpg.reshape(-1))))
        _, png = cv2.imencode(".png", bgr)
        out.append(("/xense_right/image_rect/compressed", "sensor_msgs/msg/CompressedImage", t + 3, build(
            ts, "sensor_msgs/msg/CompressedImage", header=hdr, format="png", data=png.reshape(-1))))
        out.append(("/franka_state_controller/franka_states", "franka_msgs/msg/FrankaState", t + 4, build(
            ts, "franka_msgs/msg/FrankaState", header=hdr, q=q_of(k), dq=q_of(k) * 0.5,
            **{ee_name: EE.T.reshape(-1).copy()})))
        out.append(("/joint_states", "sensor_msgs/msg/JointState", t + 5, build(
            ts, "sensor_msgs/msg/JointState", header=hdr, name=[f"panda_joint{i}" for i in range(1, 8)],
            position=q_of(k), velocity=np.zeros(7), effort=np.zeros(7))))
        v3 = "geometry_msgs/msg/Vector3"
        out.append(("/spacenav/twist", "geometry_msgs/msg/Twist", t + 6, build(
            ts, "geometry_msgs/msg/Twist", linear=build(ts, v3, x=0.1 * k, y=0.2, z=0.3),
            angular=build(ts, v3, x=0.4, y=0.5, z=0.6))))
        out.append(("/spacenav/joy", "sensor_msgs/msg/Joy", t + 7, build(
            ts, "sensor_msgs/msg/Joy", header=hdr, axes=np.full(6, 0.5, np.float32),
            buttons=np.array([k % 2, 0], np.int32))))
    return out


def write_ros1(path: Path) -> Path:
    from rosbags.rosbag1 import Writer

    ts = STORES["ros1"]
    with Writer(path) as w:
        conns: dict[str, Any] = {}
        for topic, mt, t, msg in messages("ros1"):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(msg, mt))
    return path


def write_ros2(path: Path, storage: str) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = STORES["ros2"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns: dict[str, Any] = {}
        for topic, mt, t, msg in messages("ros2"):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
            w.write(conns[topic], t, ts.serialize_cdr(msg, mt))
    return path


def write_mcap(path: Path, ros: str, **writer_opts: Any) -> Path:
    """Plain MCAP with the `mcap` writer: cdr/ros2msg, or ros1/ros1msg (keeps FrankaState's tau_J)."""
    from mcap.writer import Writer

    ts = STORES[ros]
    with path.open("wb") as f:
        w = Writer(f, **writer_opts)
        w.start(profile=ros, library="test")
        chans: dict[str, int] = {}
        for topic, mt, t, msg in messages(ros):
            if topic not in chans:
                text = ts.generate_msgdef(mt, ros_version=1 if ros == "ros1" else 2)[0]
                sid = w.register_schema(mt.replace("/msg/", "/") if ros == "ros1" else mt,
                                        f"{ros}msg", text.encode())
                chans[topic] = w.register_channel(topic, "ros1" if ros == "ros1" else "cdr", sid)
            data = ts.serialize_ros1(msg, mt) if ros == "ros1" else ts.serialize_cdr(msg, mt)
            w.add_message(chans[topic], log_time=t, data=bytes(data), publish_time=t)
        w.finish()
    return path


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        return obj.tobytes() if obj.dtype == np.uint8 else obj.tolist()
    if isinstance(obj, list):
        return [_plain(x) for x in obj]
    return obj


def write_mcap_ros2(path: Path) -> Path:
    from mcap_ros2.writer import Writer

    ts = STORES["ros2"]
    with path.open("wb") as f:
        w = Writer(f)
        schemas: dict[str, Any] = {}
        for topic, mt, t, msg in messages("ros2"):
            if mt not in schemas:
                schemas[mt] = w.register_msgdef(mt, ts.generate_msgdef(mt, ros_version=2)[0])
            w.write_message(topic, schemas[mt], _plain(msg), log_time=t, publish_time=t)
        w.finish()
    return path


WRITERS: dict[str, Callable[[Path], Path]] = {
    "rosbag1": lambda d: write_ros1(d / "run.bag"),
    "rosbag2-sqlite3": lambda d: write_ros2(d / "run_sqlite", "sqlite3"),
    "rosbag2-mcap": lambda d: write_ros2(d / "run_mcap", "mcap"),
    "mcap-ros2": lambda d: write_mcap(d / "run.mcap", "ros2"),
    "mcap-ros1": lambda d: write_mcap(d / "run1.mcap", "ros1"),
    "mcap-mcap_ros2": lambda d: write_mcap_ros2(d / "run2.mcap"),
    "mcap-no-summary": lambda d: write_mcap(d / "nosum.mcap", "ros2", use_chunking=False, use_statistics=False),
    "mcap-summary-without-channels": lambda d: write_mcap(d / "nochan.mcap", "ros2", repeat_channels=False,
                                                          repeat_schemas=False),
}


def check_log(path: Path) -> None:
    """Opens, lists topics with counts and times, and yields correctly decoded messages in order (twice)."""
    expected = messages("ros2")
    with open_log(path) as src:
        topics = {t.name: t for t in src.topics()}
        assert set(topics) == {m[0] for m in expected}
        for t in topics.values():
            assert t.count == N and t.start_ns is not None and t.end_ns is not None and t.start_ns >= T0
        assert topics["/xense_left/image_rect"].msgtype == "sensor_msgs/msg/Image"
        for _ in range(2):  # conversion reads a log twice
            got = list(src.messages())
            assert [m.log_time_ns for m in got] == [m[2] for m in expected]
            assert [(m.topic, m.msgtype) for m in got] == [(e[0], e[1]) for e in expected]
            for m in got:
                k = m.index
                if is_image_type(m.msgtype):
                    meta = image_meta(m.msgtype, m.msg)
                    assert meta.width in (None, 2 * W)
                    img = decode_image(m.msgtype, m.msg)
                    err = np.abs(img.astype(int) - frame(k).astype(int))
                    assert (err.mean() < 6) if "wrist" in m.topic else (err.max() == 0), m.topic  # wrist: JPEG
                    assert header_stamp_ns(m.msg) == T0 + k * 33_333_333
                else:
                    out = decode_lowdim(m.msgtype, m.msg)
                    if isinstance(out, RobotSample):
                        assert out.q is not None and out.ee_pose is not None
                        np.testing.assert_allclose(out.q, q_of(k))
                        np.testing.assert_allclose(out.ee_pose, EE)
                    elif isinstance(out, JointSample):
                        assert out.names[0] == "panda_joint1"
                        np.testing.assert_allclose(out.position, q_of(k))
                    elif isinstance(out, TwistSample):
                        np.testing.assert_allclose(out.axes, [0.1 * k, 0.2, 0.3, 0.4, 0.5, 0.6])
                        assert header_stamp_ns(m.msg) is None
                    else:
                        assert isinstance(out, JoySample) and list(out.buttons) == [k % 2, 0]
        only = list(src.messages(["/spacenav/joy"]))
        assert [m.index for m in only] == list(range(N))
        with pytest.raises(SourceError, match="no such topic"):
            list(src.messages(["/nope"]))


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_every_format_reads_back(tmp_path: Path, kind: str) -> None:
    path = WRITERS[kind](tmp_path)
    assert detect_format(path) == (kind if not kind.startswith("mcap") else "mcap")
    check_log(path)


def test_bare_storage_files(tmp_path: Path) -> None:
    for storage, fmt in (("sqlite3", "rosbag2-sqlite3"), ("mcap", "mcap")):
        bag = write_ros2(tmp_path / storage, storage)
        (f,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
        assert detect_format(f) == fmt
        check_log(f)


def _as_humble(bag: Path) -> Path:
    """Rewrite a fresh bag the way Humble records: db schema 3 without definitions, metadata version 5."""
    (db,) = bag.glob("*.db3")
    con = sqlite3.connect(db)
    con.execute("DROP TABLE message_definitions")
    con.execute("UPDATE schema SET schema_version = 3")
    con.commit()
    con.close()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["version"] = 5
    for t in info["topics_with_message_count"]:
        t["topic_metadata"].pop("type_description_hash", None)
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    return db


def test_db3_without_definitions_uses_tactool_types(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "humble", "sqlite3")
    db = _as_humble(bag)
    check_log(bag)
    check_log(db)


def _edit_metadata(bag: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    edit(meta["rosbag2_bagfile_information"])
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_qos_mismatch_is_read_anyway(tmp_path: Path, storage: str) -> None:
    """rosbags alone yields nothing when metadata.yaml's QoS differs from the storage's (rosbag2 `talker`)."""
    bag = write_ros2(tmp_path / "b", storage)

    def qos(info: dict[str, Any]) -> None:
        for t in info["topics_with_message_count"]:
            zero = {"sec": 0, "nsec": 0}
            t["topic_metadata"]["offered_qos_profiles"] = [{
                "history": 3, "depth": 0, "reliability": 1, "durability": 2, "deadline": zero, "lifespan": zero,
                "liveliness": 1, "liveliness_lease_duration": zero, "avoid_ros_namespace_conventions": False}]
    _edit_metadata(bag, qos)
    check_log(bag)
    with open_log(bag) as src:
        assert any("QoS" in n for n in src.notes)  # type: ignore[attr-defined]


def test_advertised_count_mismatch_is_an_error(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "b", "sqlite3")

    def inflate(info: dict[str, Any]) -> None:
        for t in info["topics_with_message_count"]:
            if t["topic_metadata"]["name"] == "/joint_states":
                t["message_count"] += 3
    _edit_metadata(bag, inflate)
    with open_log(bag) as src, pytest.raises(SourceError, match=r"b, topic /joint_states: read 4 .* advertises 7"):
        list(src.messages())


def test_db3_with_unflushed_wal(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "b", "sqlite3")
    (db,) = bag.glob("*.db3")
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA wal_autocheckpoint=0")
    con.execute("INSERT INTO messages (topic_id, timestamp, data) SELECT topic_id, timestamp + 1000000000, data "
                "FROM messages WHERE topic_id = (SELECT id FROM topics WHERE name = '/joint_states')")
    con.commit()
    out = tmp_path / "killed.db3"  # a recorder killed before the checkpoint leaves db3 + db3-wal
    shutil.copyfile(db, out)
    shutil.copyfile(db.with_name(db.name + "-wal"), out.with_name(out.name + "-wal"))
    con.close()
    assert out.with_name(out.name + "-wal").stat().st_size > 0
    with open_log(out) as src:
        assert {t.name: t.count for t in src.topics()}["/joint_states"] == 2 * N
        assert sum(1 for _ in src.messages(["/joint_states"])) == 2 * N


def test_mcap_out_of_order_stream_is_sorted(tmp_path: Path) -> None:
    from mcap.writer import Writer

    ts = STORES["ros2"]
    mt = "geometry_msgs/msg/Twist"
    path = tmp_path / "unordered.mcap"
    with path.open("wb") as f:
        w = Writer(f, use_chunking=False)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(mt, "ros2msg", ts.generate_msgdef(mt, ros_version=2)[0].encode())
        cid = w.register_channel("/spacenav/twist", "cdr", sid)
        v3 = "geometry_msgs/msg/Vector3"
        for k in (3, 1, 2, 0):
            msg = build(ts, mt, linear=build(ts, v3, x=float(k)), angular=build(ts, v3))
            w.add_message(cid, log_time=T0 + k, data=bytes(ts.serialize_cdr(msg, mt)), publish_time=T0 + k)
        w.finish()
    with open_log(path) as src:
        got = list(src.messages())
    assert [m.log_time_ns - T0 for m in got] == [0, 1, 2, 3]
    assert [m.msg.linear.x for m in got] == [0.0, 1.0, 2.0, 3.0]


@pytest.mark.parametrize("kind", ["rosbag1", "rosbag2-sqlite3", "rosbag2-mcap", "mcap-ros2", "mcap-no-summary"])
@pytest.mark.parametrize("fraction", [0.0005, 0.3, 0.7, 0.97])
def test_truncated_logs_raise_source_error(tmp_path: Path, kind: str, fraction: float) -> None:
    path = WRITERS[kind](tmp_path)
    files = [path] if path.is_file() else [p for p in path.iterdir() if p.suffix in (".db3", ".mcap")]
    target = files[0]
    data = target.read_bytes()
    target.write_bytes(data[: max(1, int(len(data) * fraction))])
    with pytest.raises(SourceError) as info, open_log(path) as src:
        src.topics()
        for _ in src.messages():
            pass
    assert path.name in str(info.value)


@pytest.mark.parametrize("name", ["x.bag", "x.mcap", "x.db3"])
def test_empty_and_garbage_files(tmp_path: Path, name: str) -> None:
    p = tmp_path / name
    p.write_bytes(b"")
    with pytest.raises(SourceError, match=rf"{name}: empty file"):
        open_log(p)
    p.write_bytes(b"this is not a log at all" * 10)
    with pytest.raises(SourceError, match=rf"{name}: unknown log format"):
        detect_format(p)
    with pytest.raises(SourceError, match="no such file"):
        open_log(tmp_path / "missing.bag")


def test_garbage_after_magic(tmp_path: Path) -> None:
    for name, magic in (("g.bag", b"#ROSBAG V2.0\n"), ("g.mcap", b"\x89MCAP0\r\n"), ("g.db3", b"SQLite format 3\x00")):
        p = tmp_path / name
        p.write_bytes(magic + bytes(range(256)) * 8)
        with pytest.raises(SourceError, match=re.escape(name)), open_log(p) as src:
            src.topics()
            list(src.messages())


def test_detect_format_folders(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "r2", "mcap")
    assert detect_format(bag) == "rosbag2-mcap"
    (tmp_path / "plain").mkdir()
    with pytest.raises(SourceError, match="not a log"):
        detect_format(tmp_path / "plain")
    bad = tmp_path / "badmeta"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("hello: world\n")
    with pytest.raises(SourceError, match=r"metadata\.yaml: not a rosbag2 metadata file"):
        detect_format(bad)


def test_find_logs(tmp_path: Path) -> None:
    root = tmp_path / "data"
    (root / "day1").mkdir(parents=True)
    write_ros1(root / "day1" / "a.bag")
    write_ros2(root / "day1" / "b", "sqlite3")
    write_ros2(root / "c", "mcap")
    ep = write_folder(root / "day2" / "ep0")
    (root / "day1" / "notes.txt").write_text("not a log")
    found = find_logs([root, root / "day1" / "a.bag", root / "c"])
    assert found == sorted([root / "c", root / "day1" / "a.bag", root / "day1" / "b", ep], key=lambda p: str(p))
    assert find_logs([root / "c"]) == [root / "c"]  # a rosbag2 folder is one log, its .mcap is not listed
    with pytest.raises(SourceError, match=r"notes\.txt"):
        find_logs([root / "day1" / "notes.txt"])
    with pytest.raises(SourceError, match="no such file"):
        find_logs([root / "nothing"])


# --- folder format -------------------------------------------------------------------------------------------


def write_folder(ep: Path) -> Path:
    import av

    ep.mkdir(parents=True)
    (ep / "episode.json").write_text(json.dumps({"task": "peel the cucumber", "success": True}))
    (ep / "tactile_left").mkdir()
    for k in range(N):
        cv2.imwrite(str(ep / "tactile_left" / f"{k:06d}.png"), frame(k)[..., ::-1])
    pd.DataFrame({"index": range(N), "timestamp_ns": [T0 + 10 * k for k in range(N)],
                  "header_ns": [T0 + 10 * k - 1 if k else 0 for k in range(N)]}).to_csv(
        ep / "tactile_left" / "timestamps.csv", index=False)
    with av.open(str(ep / "wrist.mp4"), "w") as out:
        s = out.add_stream("mpeg4", rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.options = {"qscale": "1"}
        for k in range(N):
            img = np.ascontiguousarray(cv2.resize(frame(k), (64, 48), interpolation=cv2.INTER_NEAREST), np.uint8)
            for packet in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in s.encode():
            out.mux(packet)
    pd.DataFrame({"index": range(N), "timestamp_ns": [T0 + 10 * k + 3 for k in range(N)]}).to_csv(
        ep / "wrist.timestamps.csv", index=False)
    robot: dict[str, list[float]] = {"timestamp_ns": [T0 + 10 * k + 5 for k in range(N)]}
    for i in range(7):
        robot[f"q_{i + 1}"] = [q_of(k)[i] for k in range(N)]
    for r in range(4):
        for c in range(4):
            robot[f"ee_{r}{c}"] = [EE[r, c]] * N
    robot["gripper_width"] = [0.08, 0.07, np.nan, 0.05]
    pd.DataFrame(robot).to_csv(ep / "robot_state.csv", index=False)
    sm = {"timestamp_ns": [T0 + 10 * k + 7 for k in range(N)], "x": [0.1] * N, "y": [0.2] * N, "z": [0.3] * N,
          "roll": [0.4] * N, "pitch": [0.5] * N, "yaw": [0.6] * N, "button_0": [0, 1, 0, 1], "button_1": [0] * N}
    pd.DataFrame(sm).to_parquet(ep / "spacemouse.parquet")
    return ep


def test_folder_format(tmp_path: Path) -> None:
    ep = write_folder(tmp_path / "ep")
    assert detect_format(ep) == "folder"
    with open_log(ep) as src:
        topics = {t.name: t for t in src.topics()}
        assert set(topics) == {"tactile_left", "wrist", "robot_state", "spacemouse_twist", "spacemouse_joy"}
        assert all(t.count == N for t in topics.values())
        assert topics["wrist"].start_ns == T0 + 3
        assert src.episode["task"] == "peel the cucumber"  # type: ignore[attr-defined]
        for _ in range(2):
            got = list(src.messages())
            assert [m.log_time_ns for m in got] == sorted(m.log_time_ns for m in got)
            by: dict[str, list[Any]] = {}
            for m in got:
                by.setdefault(m.topic, []).append(m)
            for k, m in enumerate(by["tactile_left"]):
                assert image_meta(m.msgtype, m.msg).width == 2 * W
                assert header_stamp_ns(m.msg) == (None if k == 0 else T0 + 10 * k - 1)
                np.testing.assert_array_equal(decode_image(m.msgtype, m.msg), frame(k))
            for k, m in enumerate(by["wrist"]):
                assert (image_meta(m.msgtype, m.msg).width, image_meta(m.msgtype, m.msg).height) == (64, 48)
                img = decode_image(m.msgtype, m.msg)
                want = cv2.resize(frame(k), (64, 48), interpolation=cv2.INTER_NEAREST)
                assert np.abs(img[8:40, 8:24].astype(int) - want[8:40, 8:24].astype(int)).mean() < 8
            robot = [r for m in by["robot_state"] if isinstance(r := decode_lowdim(m.msgtype, m.msg), RobotSample)]
            assert len(robot) == N and robot[0].ee_pose is not None
            np.testing.assert_allclose(robot[1].q, q_of(1))  # type: ignore[arg-type]
            np.testing.assert_allclose(robot[0].ee_pose, EE)
            assert [r.gripper_width for r in robot] == [0.08, 0.07, None, 0.05]
            joy = [decode_lowdim(m.msgtype, m.msg) for m in by["spacemouse_joy"]]
            assert [int(j.buttons[0]) for j in joy] == [0, 1, 0, 1]  # type: ignore[union-attr]
            twist = decode_lowdim(by["spacemouse_twist"][0].msgtype, by["spacemouse_twist"][0].msg)
            np.testing.assert_allclose(twist.axes, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])  # type: ignore[union-attr]
        # Random access into the video still works (reopens and seeks forward).
        wrist = [m for m in src.messages(["wrist"])]
        assert wrist[3].msg.load().shape == (48, 64, 3)
        assert wrist[0].msg.load().shape == (48, 64, 3)


def test_folder_errors(tmp_path: Path) -> None:
    ep = write_folder(tmp_path / "ep")
    (ep / "tactile_left" / "000003.png").unlink()
    with pytest.raises(SourceError, match=r"timestamps.csv: 4 timestamp rows for 3 frames"):
        open_log(ep).__enter__()
    ep = write_folder(tmp_path / "ep2")
    pd.DataFrame({"timestamp_ns": [3, 2], "q_1": [0, 0]}).to_csv(ep / "robot_state.csv", index=False)
    with pytest.raises(SourceError, match=r"robot_state.csv: timestamp_ns decreases at row 1"):
        open_log(ep).__enter__()
    pd.DataFrame({"timestamp_ns": [1, 2], "q_1": [0, 0]}).to_csv(ep / "robot_state.csv", index=False)
    with pytest.raises(SourceError, match=r"robot_state.csv: joint position columns incomplete: missing q_2"):
        open_log(ep).__enter__()
    (ep / "robot_state.parquet").write_bytes(b"")
    with pytest.raises(SourceError, match="keep one"):
        open_log(ep).__enter__()
    ep = write_folder(tmp_path / "ep3")
    (ep / "tactile_left" / "000001.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    with open_log(ep) as src:
        msgs = [m for m in src.messages(["tactile_left"])]
        with pytest.raises(SourceError, match=r"000001\.png: cannot load image"):
            msgs[1].msg.load()


def test_split_bag_with_overlapping_files_is_merged(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer

    ts = STORES["ros2"]
    mt = "sensor_msgs/msg/Joy"
    parts = []
    for part in range(2):  # files whose time ranges interleave
        with Writer(tmp_path / f"p{part}", version=9) as w:
            conn = w.add_connection("/spacenav/joy", mt, typestore=ts)
            for k in range(part, 10, 2):
                msg = build(ts, mt, axes=np.array([k], np.float32), buttons=np.zeros(2, np.int32))
                w.write(conn, T0 + k, ts.serialize_cdr(msg, mt))
        parts.append(tmp_path / f"p{part}")
    bag = tmp_path / "split"
    bag.mkdir()
    meta = yaml.safe_load((parts[0] / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = ["split_0.db3", "split_1.db3"]
    info["message_count"] = 10
    info["topics_with_message_count"][0]["message_count"] = 10
    info["files"] = []
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    for i, p in enumerate(parts):
        shutil.copyfile(next(p.glob("*.db3")), bag / f"split_{i}.db3")
    with open_log(bag) as src:
        got = list(src.messages())
    assert [m.log_time_ns - T0 for m in got] == list(range(10))
    assert [m.index for m in got] == list(range(10))
    assert [float(m.msg.axes[0]) for m in got] == [float(k) for k in range(10)]


def test_mcap_ros2_fallback_decoder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Schemas rosbags cannot parse are decoded by mcap_ros2 (objects with bytes data, same field names)."""
    import tactool.sources.mcap as mcap_source

    def fail(*_: Any) -> Any:
        raise ValueError("cannot parse")

    monkeypatch.setattr(mcap_source, "store_from_schema", fail)
    check_log(write_mcap(tmp_path / "x.mcap", "ros2"))


def test_inspect_log_report(tmp_path: Path) -> None:
    from tactool.inspect_log import inspect_log

    report = inspect_log(write_ros1(tmp_path / "a.bag"))
    json.dumps(report)
    assert report["format"] == "rosbag1" and report["size_bytes"] > 0 and report["message_count"] == 8 * N
    assert report["duration_s"] == pytest.approx((3 * 33_333_333 + 7) / 1e9)
    joy = next(t for t in report["topics"] if t["name"] == "/spacenav/joy")
    assert joy["count"] == N and joy["rate_hz"] == pytest.approx(30.0, rel=1e-3)
    assert report["mapping"]["roles"]["tactile_right"] == "/xense_right/image_rect/compressed"
    assert report["mapping"]["roles"]["wrist"] == "/wrist_cam/image_raw/compressed"
