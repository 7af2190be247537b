"""Logs of other labs' rigs, written by hand with rosbags' own ROS2 writer (no tactool code writes them):
any cameras and tactile sensors at any rate, joint states of any arm, wrenches, taxel arrays."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

T0 = 1_700_000_000_000_000_000
NS = 1_000_000_000


@dataclass
class Stream:
    """One topic: `kind` image | joints | wrench | array | twist | pose; `make(i, t_s)` gives the i-th
    message's payload (an RGB frame, (names, position[, effort]), a (6,) wrench, a float32 array, (xyz,
    quaternion xyzw))."""

    topic: str
    kind: str
    hz: float
    make: Callable[[int, float], Any]
    frame_id: str = ""

    def times(self, seconds: float) -> npt.NDArray[np.int64]:
        return times(self.hz, seconds)


def times(hz: float, seconds: float) -> npt.NDArray[np.int64]:
    """The message times of a stream at `hz` over `seconds`."""
    return T0 + np.round(np.arange(0.0, seconds, 1.0 / hz) * NS).astype(np.int64)


def frames(topic: str, hz: float, images: list[npt.NDArray[np.uint8]]) -> Stream:
    """An image stream publishing `images` in turn."""
    return Stream(topic, "image", hz, lambda i, t: images[i])


MSGTYPE = {"image": "sensor_msgs/msg/Image", "joints": "sensor_msgs/msg/JointState",
           "wrench": "geometry_msgs/msg/WrenchStamped", "array": "std_msgs/msg/Float32MultiArray",
           "twist": "geometry_msgs/msg/Twist", "pose": "geometry_msgs/msg/PoseStamped"}


def _message(ts: Any, kind: str, payload: Any, t_ns: int, frame_id: str) -> Any:
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](sec=t_ns // NS, nanosec=t_ns % NS)
    header = t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    if kind == "image":
        h, w = payload.shape[:2]
        return t[MSGTYPE[kind]](header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3,
                                data=np.ascontiguousarray(payload).reshape(-1))
    if kind == "joints":
        names, pos, *rest = payload
        eff = np.asarray(rest[0], np.float64) if rest else np.zeros(0)
        return t[MSGTYPE[kind]](header=header, name=list(names), position=np.asarray(pos, np.float64),
                                velocity=np.zeros(0), effort=eff)
    if kind == "wrench":
        v = t["geometry_msgs/msg/Vector3"]
        w6 = [float(x) for x in payload]
        return t[MSGTYPE[kind]](header=header, wrench=t["geometry_msgs/msg/Wrench"](force=v(*w6[:3]),
                                                                                   torque=v(*w6[3:])))
    if kind == "array":
        a = np.asarray(payload, np.float32)
        dims, stride = [], int(a.size)
        for i, n in enumerate(a.shape):
            dims.append(t["std_msgs/msg/MultiArrayDimension"](label=f"dim{i}", size=int(n), stride=stride))
            stride //= max(int(n), 1)
        layout = t["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
        return t[MSGTYPE[kind]](layout=layout, data=a.reshape(-1))
    if kind == "pose":  # payload: (xyz, quaternion x y z w)
        xyz, quat = payload
        pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](*map(float, xyz)),
                                           orientation=t["geometry_msgs/msg/Quaternion"](*map(float, quat)))
        return t[MSGTYPE[kind]](header=header, pose=pose)
    if kind == "twist":
        v = t["geometry_msgs/msg/Vector3"]
        return t[MSGTYPE[kind]](linear=v(*map(float, payload[:3])), angular=v(*map(float, payload[3:])))
    raise ValueError(kind)


def write_bag(path: Path, streams: Iterable[Stream], seconds: float) -> Path:
    """A ROS2 bag (sqlite3) at `path`: every stream's messages at its rate, stamped with their time."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs: list[tuple[int, int, Any, Any]] = []
    with Writer(path, version=8) as w:
        for k, s in enumerate(streams):
            conn = w.add_connection(s.topic, MSGTYPE[s.kind], typestore=ts)
            for i, t_ns in enumerate(s.times(seconds).tolist()):
                msg = _message(ts, s.kind, s.make(i, (t_ns - T0) / NS), t_ns, s.frame_id)
                msgs.append((t_ns, k, conn, ts.serialize_cdr(msg, MSGTYPE[s.kind])))
        for t_ns, _, conn, data in sorted(msgs, key=lambda m: (m[0], m[1])):
            w.write(conn, t_ns, data)
    return path


def gel_frames(seconds: float, hz: float, shape: tuple[int, int] = (24, 32), seed: int = 0,
               press: tuple[float, float] = (0.3, 0.7)) -> list[npt.NDArray[np.uint8]]:
    """A tactile sensor's frames: sensor noise always, and a moving imprint while pressed (fractions of
    the episode), so every frame differs from the one before."""
    rng = np.random.default_rng(seed)
    n = len(np.arange(0.0, seconds, 1.0 / hz))
    base = rng.integers(60, 200, (*shape, 3)).astype(np.int16)
    out = []
    for i in range(n):
        f = base + rng.integers(-2, 3, base.shape)
        if press[0] <= i / n < press[1]:
            c = int((i / n - press[0]) / (press[1] - press[0]) * (shape[1] - 8))
            f[4:-4, c:c + 8] += 50
        out.append(np.clip(f, 0, 255).astype(np.uint8))
    return out


def camera(topic: str, hz: float, seconds: float, seed: int, shape: tuple[int, int] = (64, 80)) -> Stream:
    rng = np.random.default_rng(seed)
    frames = [rng.integers(0, 255, (*shape, 3), dtype=np.uint8) for _ in range(len(np.arange(0, seconds, 1 / hz)))]
    return Stream(topic, "image", hz, lambda i, t: frames[i])


def joints(topic: str, names: list[str], hz: float = 50.0, effort: bool = False) -> Stream:
    n = len(names)

    def make(i: int, t: float) -> Any:
        q = 0.3 * np.sin(t + np.arange(n))
        return (names, q, 0.5 * np.cos(t + np.arange(n))) if effort else (names, q)

    return Stream(topic, "joints", hz, make)


def q_of(t: npt.NDArray[np.float64], n: int) -> npt.NDArray[np.float64]:
    """The joint positions `joints` writes at times t [s] (for an independent check)."""
    return 0.3 * np.sin(t[:, None] + np.arange(n)[None, :])
