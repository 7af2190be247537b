"""Helpers several test modules share: where the optional real data is, the tactool command in a fresh
process, tactool's JSON Schemas, file digests, decoded images and video frames, a dataset that lerobot writes by
itself, a dataset's episodes metadata for comparing two runs, a no-op convert progress and a free TCP port."""

from __future__ import annotations

import hashlib
import os
import socket
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

# Real third-party data (logs, recordings, tools) beside the checkout; tests that need it skip without it.
SHARED = Path(os.environ.get("TACTOOL_SHARED", Path(__file__).resolve().parents[2] / "shared"))
REFDATA = SHARED / "refdata"


def run_tactool(*args: str, module: Sequence[str] = ("tactool",)) -> subprocess.CompletedProcess[str]:
    """`python -m tactool ARGS` (or another `module`, e.g. torchrun) in a fresh process, so stdout, stderr and
    the exit code are exactly what a user gets; offline, as every test is."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    return subprocess.run([sys.executable, "-m", *module, *args], capture_output=True, text=True, check=False,
                          env=env)


def schema(name: str) -> dict[str, Any]:
    """The JSON Schema `name` (e.g. "manifest") as the package ships it."""
    from tactool.schemas import load

    return dict(load(name))


def digests(root: Path) -> dict[str, str]:
    """sha256 of every file below `root`, by relative path: equal digests mean the tree was left alone."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def video_frames(path: Path) -> list[npt.NDArray[Any]]:
    """Every frame of one video file as RGB (uint8), decoded with PyAV alone (no tactool code in the path)."""
    import av

    with av.open(str(path)) as c:
        frames: list[npt.NDArray[Any]] = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    return frames


def imread(path: Path) -> npt.NDArray[Any]:
    """An image file as OpenCV reads it (BGR); fails the test where OpenCV cannot read it (it returns None)."""
    import cv2

    img = cv2.imread(str(path))
    assert img is not None, f"OpenCV cannot read {path}"
    return img


def imdecode(data: bytes | npt.NDArray[Any]) -> npt.NDArray[Any]:
    """Encoded image bytes (JPEG, PNG) as BGR; fails the test where OpenCV cannot decode them."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, f"OpenCV cannot decode these {len(data)} bytes"
    return img


def lerobot_dataset(root: Path, features: dict[str, Any], lengths: Sequence[int],
                    frame: Callable[[int], dict[str, Any]], *, repo_id: str, fps: int, use_videos: bool) -> Path:
    """A dataset written by lerobot's own writer, without tactool: episodes of `lengths` frames, frame i of
    each from `frame(i)` (called in order, so a seeded generator inside it gives the same data every run)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tactool.dataset import lerobot_compat

    lerobot_compat.quiet_encoders()
    ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features, root=root, robot_type="other",
                               use_videos=use_videos, video_backend=lerobot_compat.video_backend())
    for n in lengths:
        for i in range(n):
            ds.add_frame(frame(i))
        ds.save_episode()
    ds.finalize()
    return root


def episodes_meta(path: Path) -> dict[str, list[Any]]:
    """A meta/episodes parquet file as columns of plain values, its video timestamps rounded to 1 ns: lerobot
    sums the per-file offsets in another order when a dataset was appended to or joined from shards, which
    changes their last bit."""
    import pandas as pd

    df = pd.read_parquet(path)
    ts = [c for c in df.columns if c.startswith("videos/") and c.endswith("_timestamp")]
    df[ts] = df[ts].round(9)
    table: dict[str, list[Any]] = df.map(lambda v: v.tolist() if hasattr(v, "tolist") else v).to_dict("list")
    return table


class QuietProgress:
    """A convert progress that does nothing; tests subclass it to interrupt a run at a chosen moment."""

    def log_started(self, path: Path, index: int, total: int, frames: int) -> None:
        pass

    def frame_done(self, done: int) -> None:
        pass

    def log_finished(self, path: Path, error: str | None) -> None:
        pass


def free_port() -> int:
    """A TCP port nothing listens on right now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
