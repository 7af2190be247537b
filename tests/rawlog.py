"""Independent readers for the round-trip tests: the raw messages of a synthetic log through the real
third-party readers (rosbags, mcap_ros2, pandas/cv2), without any tactool code in the reading path."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tests.helpers import imread

TAC = {"left": "/xense/left/rectify", "right": "/xense/right/rectify"}
FRANKA = "/franka_state_controller/franka_states"


def _stamp(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))


def _image(msg: Any) -> np.ndarray:
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    img = data.reshape(msg.height, msg.step)[:, : msg.width * 3].reshape(msg.height, msg.width, 3)
    return img[..., ::-1] if msg.encoding == "bgr8" else img


def _q(msg: Any) -> np.ndarray:
    return np.asarray(msg.q, dtype=np.float64)


def read(path: Path, fmt: str) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(header stamp ns, payload)] for the tactile streams (RGB arrays) and the robot state (q)."""
    want = {TAC["left"]: _image, TAC["right"]: _image, FRANKA: _q}
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in want}
    if fmt in ("rosbag1", "rosbag2-sqlite3", "rosbag2-mcap"):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        root = Path(__file__).resolve().parents[1] / "tactool" / "decode" / "msgs" / "ros2" / "franka_msgs"
        types: dict[str, Any] = {}
        for f in root.glob("*.msg"):
            types.update(get_types_from_msg(f.read_text(), f"franka_msgs/msg/{f.stem}"))
        store.register(types)
        with AnyReader([path], default_typestore=store) as r:
            conns = [c for c in r.connections if c.topic in want]
            for c, _t, raw in r.messages(connections=conns):
                msg = r.deserialize(raw, c.msgtype)
                out[c.topic].append((_stamp(msg), want[c.topic](msg)))
    elif fmt == "mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with path.open("rb") as stream:
            for _s, ch, _m, msg in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=list(want)):
                out[ch.topic].append((_stamp(msg), want[ch.topic](msg)))
    elif fmt == "folder":
        import pandas as pd

        for side, topic in TAC.items():
            ts = pd.read_csv(path / f"tactile_{side}" / "timestamps.csv")
            files = sorted(p for p in (path / f"tactile_{side}").iterdir() if p.suffix in (".png", ".jpg"))
            for hdr, f in zip(ts["header_ns"], files, strict=True):
                out[topic].append((int(hdr), cv2.cvtColor(imread(f), cv2.COLOR_BGR2RGB)))
        rs = pd.read_parquet(path / "robot_state.parquet")
        qcols = [f"q_{i}" for i in range(1, 8)]
        tcol = "header_ns" if "header_ns" in rs.columns else "timestamp_ns"
        out[FRANKA] = [(int(t), row) for t, row in zip(rs[tcol], rs[qcols].to_numpy(), strict=True)]
    else:
        raise ValueError(fmt)
    return out


def nearest_index(times: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.abs(times[None, :] - grid[:, None]).argmin(axis=1)


def held(d: np.ndarray, repeated: np.ndarray, max_steps: int = 3) -> np.ndarray:
    """The repeat rule: a step that repeats the previous step's frame takes the view's last measured delta,
    for up to `max_steps` steps in a row (0 beyond)."""
    out, last, run = d.copy(), 0.0, 0
    for t in range(1, len(d)):
        if repeated[t]:
            run += 1
            out[t] = last if run <= max_steps else 0.0
        else:
            run, last = 0, d[t]
    return out


def reference_rho(left: list[np.ndarray], right: list[np.ndarray], left_index: np.ndarray | None = None,
                  right_index: np.ndarray | None = None) -> np.ndarray:
    """rho from the grid's frames; `*_index`: which message each grid frame is (a repeat: the same message as
    the step before), else repeats are identical frames."""
    def deltas(frames: list[np.ndarray], index: np.ndarray | None) -> np.ndarray:
        d = np.zeros(len(frames))
        for t in range(1, len(frames)):
            d[t] = np.abs(frames[t].astype(np.int16) - frames[t - 1].astype(np.int16)).mean() / 255.0
        rep = (np.r_[False, index[1:] == index[:-1]] if index is not None
               else np.array([False] + [np.array_equal(a, b) for a, b in itertools.pairwise(frames)]))
        return held(d, rep)

    return np.maximum(deltas(left, left_index), deltas(right, right_index))


def reference_gate(rho: np.ndarray) -> np.ndarray:
    z = np.clip(4.0 * (rho - 0.002) / (0.001 + 1e-6), -30, 30)
    return 0.15 + 0.85 / (1 + np.exp(-z))
