"""tactool's folder format (tactool/schemas/folder-format.md): image files or videos plus CSV/parquet tables.

Image frames are yielded as lazy `ImageFile` records: pass 1 of a conversion reads timestamps and sizes only,
pass 2 calls `load()`. Video frames are decoded in order from one decoder per stream, so loading frames in
order costs one decode each.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from tactool.decode.image import decode_encoded, probe_size
from tactool.decode.types import ImageMeta, JoySample, RobotSample, TwistSample
from tactool.errors import MessageError, SourceError
from tactool.sources.base import Message, TopicInfo
from tactool.sources.util import describe

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
TABLES = ("robot_state", "spacemouse")
SPACEMOUSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
SPACEMOUSE_BUTTONS = ("button_0", "button_1")
Q_COLS = tuple(f"q_{i}" for i in range(1, 8))
DQ_COLS = tuple(f"dq_{i}" for i in range(1, 8))
EE_COLS = tuple(f"ee_{r}{c}" for r in range(4) for c in range(4))


def is_folder_log(path: Path) -> bool:
    if not path.is_dir():
        return False
    if (path / "episode.json").is_file() or any(path.glob("*.timestamps.csv")):
        return True
    if any((path / f"{t}{s}").is_file() for t in TABLES for s in (".csv", ".parquet")):
        return True
    return any((d / "timestamps.csv").is_file() for d in path.iterdir() if d.is_dir())


@dataclass(frozen=True, eq=False)
class ImageFile:
    """One frame of a folder image stream; `load()` gives (H, W, 3) uint8 RGB."""

    header_ns: int | None
    _meta: Callable[[], ImageMeta] = field(repr=False)
    _load: Callable[[], npt.NDArray[np.uint8]] = field(repr=False)

    @cached_property
    def meta(self) -> ImageMeta:
        return self._meta()

    def load(self) -> npt.NDArray[np.uint8]:
        return self._load()


class _Video:
    """Sequential decoding of one video with PyAV; reopens only when asked for an earlier frame."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._container: Any = None
        self._frames: Iterator[Any] | None = None
        self._next = 0
        self._last: tuple[int, npt.NDArray[np.uint8]] | None = None
        import av

        try:
            with av.open(str(path)) as c:
                s = c.streams.video[0]
                self.meta = ImageMeta(width=int(s.codec_context.width), height=int(s.codec_context.height),
                                      encoding=f"video/{s.codec_context.name}")
                self.frames_hint = int(s.frames or 0)
        except Exception as err:  # av raises FFmpegError subclasses, IndexError (no stream)
            raise SourceError(path, f"cannot open video: {describe(err)}") from err

    def frame(self, i: int) -> npt.NDArray[np.uint8]:
        if self._last is not None and self._last[0] == i:
            return self._last[1]
        import av

        try:
            if self._frames is None or i < self._next:
                self.close()
                self._container = av.open(str(self.path))
                self._frames = self._container.decode(video=0)
                self._next = 0
            assert self._frames is not None
            while True:
                frame = next(self._frames, None)
                if frame is None:
                    raise SourceError(self.path, f"the video has {self._next} frames but its timestamps list more",
                                      index=i)
                self._next += 1
                if self._next - 1 == i:
                    arr = np.ascontiguousarray(frame.to_ndarray(format="rgb24"), dtype=np.uint8)
                    self._last = (i, arr)
                    return arr
        except SourceError:
            raise
        except Exception as err:
            raise SourceError(self.path, f"cannot decode video frame: {describe(err)}", index=i) from err

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container, self._frames = None, None


def _read_table(path: Path) -> pd.DataFrame:
    try:
        return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except Exception as err:  # pandas/pyarrow parse errors of many kinds
        raise SourceError(path, f"cannot read table: {describe(err)}") from err


def _ints(df: pd.DataFrame, col: str, path: Path, *, optional: bool = False) -> npt.NDArray[np.int64] | None:
    if col not in df.columns:
        if optional:
            return None
        raise SourceError(path, f"missing column {col!r} (has {', '.join(map(str, df.columns))})")
    values = pd.to_numeric(df[col], errors="coerce")
    if optional:
        return np.asarray(values.fillna(0).astype(np.int64).to_numpy(), dtype=np.int64)
    if values.isna().any():
        row = int(np.flatnonzero(values.isna().to_numpy())[0])
        raise SourceError(path, f"column {col!r} has a missing or non-numeric value in row {row}")
    return np.asarray(values.astype(np.int64).to_numpy(), dtype=np.int64)


def _times(df: pd.DataFrame, path: Path) -> npt.NDArray[np.int64]:
    ts = _ints(df, "timestamp_ns", path)
    assert ts is not None
    if ts.size > 1 and (bad := np.flatnonzero(np.diff(ts) < 0)).size:
        raise SourceError(path, f"timestamp_ns decreases at row {int(bad[0]) + 1}: rows must be in time order")
    return ts


def _floats(df: pd.DataFrame, cols: tuple[str, ...], path: Path, what: str) -> npt.NDArray[np.float64] | None:
    have = [c for c in cols if c in df.columns]
    if not have:
        return None
    if len(have) != len(cols):
        missing = [c for c in cols if c not in df.columns]
        raise SourceError(path, f"{what} columns incomplete: missing {', '.join(missing)}")
    try:
        return df[list(cols)].to_numpy(dtype=np.float64)
    except (ValueError, TypeError) as err:
        raise SourceError(path, f"{what} columns are not numeric: {err}") from err


@dataclass
class _Stream:
    name: str
    msgtype: str
    times: npt.NDArray[np.int64]
    make: Callable[[int], Any]  # row index -> message payload


class FolderSource:
    format = "folder"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.notes: list[str] = []
        self.episode: dict[str, Any] = {}
        self._streams: dict[str, _Stream] = {}
        self._videos: list[_Video] = []
        self._opened = False

    def __enter__(self) -> FolderSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        for v in self._videos:
            v.close()

    def open(self) -> None:
        if self._opened:
            return
        if not self.path.is_dir():
            raise SourceError(self.path, "not a folder")
        meta = self.path / "episode.json"
        if meta.is_file():
            try:
                self.episode = dict(json.loads(meta.read_text()))
            except (ValueError, TypeError) as err:
                raise SourceError(meta, f"invalid episode.json: {err}") from err
        for entry in sorted(self.path.iterdir()):
            if entry.is_dir() and (entry / "timestamps.csv").is_file():
                self._add(self._image_dir(entry))
            elif entry.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in entry.iterdir()):
                raise SourceError(entry, "image stream without timestamps.csv")
            elif entry.is_file() and entry.name.endswith(".timestamps.csv"):
                self._add(self._video(entry))
        for table in TABLES:
            found = [self.path / f"{table}{s}" for s in (".csv", ".parquet") if (self.path / f"{table}{s}").is_file()]
            if len(found) > 1:
                raise SourceError(self.path, f"both {found[0].name} and {found[1].name}: keep one")
            if found and table == "robot_state":
                self._add(self._robot(found[0]))
            elif found:
                for s in self._spacemouse(found[0]):
                    self._add(s)
        self._opened = True

    def _add(self, s: _Stream) -> None:
        if s.name in self._streams:
            raise SourceError(self.path, f"two streams named {s.name!r} (a folder and a video?)")
        self._streams[s.name] = s

    def _stamps(self, csv: Path, n: int | None) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64] | None]:
        df = _read_table(csv)
        ts = _times(df, csv)
        if n is not None and len(ts) != n:
            raise SourceError(csv, f"{len(ts)} timestamp rows for {n} frames")
        return ts, _ints(df, "header_ns", csv, optional=True)

    def _image_dir(self, folder: Path) -> _Stream:
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        ts, hdr = self._stamps(folder / "timestamps.csv", len(files))

        def make(i: int) -> ImageFile:
            f = files[i]
            return ImageFile(header_ns=_header(hdr, i),
                             _meta=lambda: _file_meta(f), _load=lambda: _load_file(f))

        return _Stream(folder.name, "tactool/ImageFile", ts, make)

    def _video(self, csv: Path) -> _Stream:
        name = csv.name[: -len(".timestamps.csv")]
        video_path = csv.with_name(f"{name}.mp4")
        if not video_path.is_file():
            raise SourceError(csv, f"timestamps without their video {video_path.name}")
        video = _Video(video_path)
        self._videos.append(video)
        ts, hdr = self._stamps(csv, video.frames_hint or None)

        def make(i: int) -> ImageFile:
            return ImageFile(header_ns=_header(hdr, i),
                             _meta=lambda: video.meta, _load=lambda: video.frame(i))

        return _Stream(name, "tactool/ImageFile", ts, make)

    def _robot(self, path: Path) -> _Stream:
        df = _read_table(path)
        ts = _times(df, path)
        q = _floats(df, Q_COLS, path, "joint position")
        if q is None:
            raise SourceError(path, f"missing columns {', '.join(Q_COLS)}")
        dq = _floats(df, DQ_COLS, path, "joint velocity")
        ee = _floats(df, EE_COLS, path, "end-effector pose")
        grip = df["gripper_width"].to_numpy(dtype=np.float64) if "gripper_width" in df.columns else None

        def make(i: int) -> RobotSample:
            width = None if grip is None or np.isnan(grip[i]) else float(grip[i])
            return RobotSample(q=q[i].copy(), dq=None if dq is None else dq[i].copy(),
                               ee_pose=None if ee is None else ee[i].reshape(4, 4).copy(), gripper_width=width)

        return _Stream("robot_state", "tactool/RobotSample", ts, make)

    def _spacemouse(self, path: Path) -> list[_Stream]:
        df = _read_table(path)
        ts = _times(df, path)
        axes = _floats(df, SPACEMOUSE_AXES, path, "SpaceMouse axis")
        buttons = _floats(df, SPACEMOUSE_BUTTONS, path, "SpaceMouse button")
        if axes is None or buttons is None:
            raise SourceError(path, f"needs columns timestamp_ns, {', '.join(SPACEMOUSE_AXES + SPACEMOUSE_BUTTONS)}")
        # Checked as the ROS decoders check Twist/Joy: these become actions with nothing checking them after.
        if (bad := np.flatnonzero(~np.isfinite(np.hstack([axes, buttons])).all(axis=1))).size:
            row = int(bad[0])
            raise SourceError(path, f"row {row} has NaN/inf SpaceMouse axes or buttons", time_ns=int(ts[row]))
        return [
            _Stream("spacemouse_twist", "tactool/TwistSample", ts, lambda i: TwistSample(axes=axes[i].copy())),
            _Stream("spacemouse_joy", "tactool/JoySample", ts,
                    lambda i: JoySample(axes=axes[i].copy(), buttons=buttons[i].astype(np.int32))),
        ]

    def topics(self) -> list[TopicInfo]:
        self.open()
        return [TopicInfo(name=s.name, msgtype=s.msgtype, count=len(s.times),
                          start_ns=int(s.times[0]) if len(s.times) else None,
                          end_ns=int(s.times[-1]) if len(s.times) else None)
                for s in sorted(self._streams.values(), key=lambda s: s.name)]

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        self.open()
        wanted = sorted(self._streams) if topics is None else sorted(set(topics))
        if unknown := [t for t in wanted if t not in self._streams]:
            raise SourceError(self.path, f"no such stream(s) {', '.join(unknown)}; the folder has "
                              f"{', '.join(sorted(self._streams)) or 'none'}")

        def rows(order: int, s: _Stream) -> Iterator[tuple[int, int, int, _Stream]]:
            for i, t in enumerate(s.times):
                yield int(t), order, i, s

        merged = heapq.merge(*(rows(k, self._streams[t]) for k, t in enumerate(wanted)))
        for t, _, i, s in merged:
            yield Message(topic=s.name, msgtype=s.msgtype, index=i, log_time_ns=t, msg=s.make(i))


def _header(hdr: npt.NDArray[np.int64] | None, i: int) -> int | None:
    return int(hdr[i]) or None if hdr is not None else None  # 0 = unset


def _file_meta(path: Path) -> ImageMeta:
    try:
        with path.open("rb") as f:
            head = f.read(65536)
    except OSError as err:
        raise SourceError(path, f"cannot read image: {err}") from err
    magic = "png" if head.startswith(b"\x89PNG") else "jpeg" if head.startswith(b"\xff\xd8") else None
    kind = magic or path.suffix[1:]
    if head and magic is None:  # an empty file is left to the size check ("unreadable")
        raise MessageError(f"{path.name} is neither PNG nor JPEG data (it starts with {head[:8]!r}); folder "
                           f"frames must be {', '.join(IMAGE_SUFFIXES)} files")
    size = probe_size(head)
    return ImageMeta(width=size[0] if size else None, height=size[1] if size else None, encoding=kind)


def _load_file(path: Path) -> npt.NDArray[np.uint8]:
    try:
        return decode_encoded(path.read_bytes(), path.suffix.lower().lstrip("."))
    except (OSError, ValueError) as err:
        raise SourceError(path, f"cannot load image: {err}") from err
