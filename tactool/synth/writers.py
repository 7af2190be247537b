"""Container writers: each takes an episode's records (in log-time order) and writes one log.

ROS1 bags and ROS2 bags go through rosbags' writers (which embed the message definitions: the ROS1 .msg in
the connection header, the ROS2 .msg in the sqlite3 `message_definitions` table or the MCAP schema); the
plain MCAP file is written with mcap's writer in the ROS2 profile, each schema the ROS2 .msg text of its type
with its dependencies appended (ros2msg encoding), so mcap_ros2's decoder reads it.
Chunks are left uncompressed, as `rosbag record` and `ros2 bag record` do by default: the images dominate.
Each writer registers the topics of `types` (topic -> ROS2 type name: `tactool.synth.rigs.topic_types`), in
its order, before the first message.
"""

from __future__ import annotations

import json
import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from tactool.messages import ros as rosmsg
from tactool.messages.records import (
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOY,
    TOPIC_TAC_L,
    TOPIC_TAC_R,
    TOPIC_THIRD,
    TOPIC_WRIST,
    Record,
)

Writer = Callable[[Path, Iterable[Record], dict[str, str]], None]


def prefetch(recs: Iterable[Record], depth: int = 16) -> Iterator[Record]:
    """Produce records in a background thread: rendering (cv2/numpy, GIL released) then overlaps with
    serialising and writing. Order is kept; an exception in the producer is re-raised here."""
    q: queue.Queue[Record | BaseException | None] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Record | BaseException | None) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for rec in recs:
                if not put(rec):
                    return
            put(None)
        except BaseException as err:  # handed to the consumer, which raises it
            put(err)

    worker = threading.Thread(target=produce, name="synth-render", daemon=True)
    worker.start()
    try:
        while (item := q.get()) is not None:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()


def write_rosbag1(path: Path, recs: Iterable[Record], types: dict[str, str]) -> None:
    from rosbags.rosbag1 import Writer as Bag1Writer

    store = rosmsg.typestore("ros1")
    with Bag1Writer(path) as bag:
        conns = {topic: bag.add_connection(topic, msgtype, typestore=store, callerid=_node(topic))
                 for topic, msgtype in types.items()}
        for rec in recs:
            _, data = rosmsg.serialize(rec, "ros1")
            bag.write(conns[rec.topic], rec.log_ns, data)


def _rosbag2(storage: str) -> Writer:
    def write(path: Path, recs: Iterable[Record], types: dict[str, str]) -> None:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Bag2Writer

        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        store = rosmsg.typestore("ros2")
        with Bag2Writer(path, version=9, storage_plugin=plugin) as bag:
            conns = {topic: bag.add_connection(topic, msgtype, typestore=store) for topic, msgtype in types.items()}
            for rec in recs:
                _, data = rosmsg.serialize(rec, "ros2")
                bag.write(conns[rec.topic], rec.log_ns, data)

    return write


def write_mcap(path: Path, recs: Iterable[Record], types: dict[str, str]) -> None:
    """A ROS2-profile MCAP as mcap_ros2's writer makes it (ros2msg schemas, CDR messages), with the CDR from
    rosbags' serializer: byte-identical to mcap_ros2's encoder and three times faster on FrankaState."""
    from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    with path.open("xb") as fh:
        writer = McapWriter(fh, compression=CompressionType.NONE)
        writer.start(profile=Profile.ROS2, library="tactool-synth")
        channels: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for topic, msgtype in types.items():
            if msgtype not in schemas:
                schemas[msgtype] = writer.register_schema(msgtype, SchemaEncoding.ROS2,
                                                          rosmsg.msgdef_ros2(msgtype).encode())
            channels[topic] = writer.register_channel(topic, MessageEncoding.CDR, schemas[msgtype])
        for rec in recs:
            _, data = rosmsg.serialize(rec, "ros2")
            writer.add_message(channels[rec.topic], log_time=rec.log_ns, data=bytes(data),
                               publish_time=rec.log_ns, sequence=rec.seq)
        writer.finish()


def _node(topic: str) -> str:
    """The publishing node, as `rosbag record` notes it in the connection header."""
    return {"/camera_third": "/camera_third/realsense2_camera", "/camera_wrist": "/camera_wrist/realsense2_camera",
            "/camera_side": "/camera_side/realsense2_camera", "/camera_top": "/camera_top/realsense2_camera",
            "/left_wrist": "/left_wrist/realsense2_camera", "/right_wrist": "/right_wrist/realsense2_camera",
            "/xense": "/xense_node", "/anyskin": "/anyskin_node", "/ft_sensor": "/ft_sensor_driver",
            "/franka_state_controller": "/franka_control", "/franka_gripper": "/franka_gripper",
            "/left_arm": "/left_arm/franka_control", "/right_arm": "/right_arm/franka_control",
            "/joint_states": "/robot_driver", "/joint_target": "/teleop", "/gripper": "/gripper_driver",
            "/spacenav": "/spacenav", "/task": "/teleop"}.get("/" + topic.split("/")[1], "/synth")


# -- folder format ------------------------------------------------------------------------------------------

FOLDER_STREAMS = {TOPIC_THIRD: "third_person", TOPIC_WRIST: "wrist", TOPIC_TAC_L: "tactile_left",
                  TOPIC_TAC_R: "tactile_right"}
# Camera PNGs get fast deflate (~7 ms a frame at 640x480, 7x smaller); tactile PNGs are stored: their
# sensor noise halves deflate's gain at 15-25 ms a frame, too slow for synthesising faster than real time.
PNG_CAMERA = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
PNG_TACTILE = [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def _write_image(path: Path, rec: Record) -> None:
    if rec.kind == "jpeg":
        path.write_bytes(rec.data)
        return
    camera = rec.encoding == "rgb8"
    img = cv2.cvtColor(rec.data, cv2.COLOR_RGB2BGR) if camera else rec.data
    ok, buf = cv2.imencode(".png", img, PNG_CAMERA if camera else PNG_TACTILE)
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    path.write_bytes(buf.tobytes())


def write_folder(path: Path, recs: Iterable[Record], types: dict[str, str]) -> None:
    """The standard rig's streams in the folder format (`types` is not needed: its layout is fixed)."""
    path.mkdir(parents=False, exist_ok=False)
    stamps: dict[str, list[tuple[int, int, int]]] = {name: [] for name in FOLDER_STREAMS.values()}
    for name in stamps:
        (path / name).mkdir()
    robot: list[dict[str, Any]] = []
    widths: list[tuple[int, float]] = []
    mouse: list[list[float]] = []
    pending: list[Future[None]] = []
    with ThreadPoolExecutor(max_workers=2) as pool:
        for rec in recs:
            base = rec.topic.removesuffix("/compressed")
            if base in FOLDER_STREAMS:
                name = FOLDER_STREAMS[base]
                idx = len(stamps[name])
                ext = "jpg" if rec.kind == "jpeg" else "png"
                pending.append(pool.submit(_write_image, path / name / f"{idx:06d}.{ext}", rec))
                stamps[name].append((idx, rec.log_ns, rec.header_ns))
                if len(pending) > 8:  # bound the frames held in memory
                    pending.pop(0).result()
            elif rec.topic == TOPIC_FRANKA:
                robot.append(_robot_row(rec))
            elif rec.topic == TOPIC_GRIPPER:
                widths.append((rec.log_ns, float(np.sum(rec.data.position))))
            elif rec.topic == TOPIC_JOY:
                mouse.append([rec.log_ns, *rec.data[0].tolist(), *rec.data[1].tolist()])
            elif rec.kind == "task":
                (path / "episode.json").write_text(json.dumps({"task": rec.data, "success": True}, indent=2) + "\n")
        for f in pending:
            f.result()
    for name, rows in stamps.items():
        pd.DataFrame(rows, columns=["index", "timestamp_ns", "header_ns"]).to_csv(path / name / "timestamps.csv",
                                                                                 index=False)
    table = pd.DataFrame(robot)
    # The gripper reports at its own rate; the table holds its latest width at each robot sample.
    g = np.array(widths) if widths else np.zeros((1, 2))
    table["gripper_width"] = np.interp(table["timestamp_ns"].to_numpy(np.float64), g[:, 0], g[:, 1])
    table.to_parquet(path / "robot_state.parquet", index=False)
    cols = ["timestamp_ns", "x", "y", "z", "roll", "pitch", "yaw", "button_0", "button_1"]
    sm = pd.DataFrame(mouse, columns=cols)
    sm = sm.astype({"timestamp_ns": "int64", "button_0": "int64", "button_1": "int64"})
    sm.to_csv(path / "spacemouse.csv", index=False)


def _robot_row(rec: Record) -> dict[str, Any]:
    f = rec.data
    row: dict[str, Any] = {"timestamp_ns": rec.log_ns}  # the columns of tactool/schemas/folder-format.md only
    row.update({f"q_{i + 1}": float(v) for i, v in enumerate(f.q)})
    row.update({f"dq_{i + 1}": float(v) for i, v in enumerate(f.dq)})
    ee = f.o_t_ee.reshape(4, 4, order="F")  # back to the row-major matrix the folder format stores
    row.update({f"ee_{r}{c}": float(ee[r, c]) for r in range(4) for c in range(4)})
    return row


WRITERS: dict[str, tuple[str, Writer]] = {
    "rosbag1": (".bag", write_rosbag1),
    "rosbag2-sqlite3": ("", _rosbag2("sqlite3")),
    "rosbag2-mcap": ("", _rosbag2("mcap")),
    "mcap": (".mcap", write_mcap),
    "folder": ("", write_folder),
}

