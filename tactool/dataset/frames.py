"""Decoded frames of one image feature of one episode, whatever the storage: video (decoded with PyAV from
the episode's span of its mp4 file) or image (PNG/JPEG bytes in the data parquet)."""

from __future__ import annotations

from collections.abc import Generator, Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.dataset.reader import data_files, info
from tactool.errors import DatasetError

U8 = npt.NDArray[np.uint8]


def storage(root: Path, key: str) -> str:
    """'video' or 'image' for an image feature; DatasetError naming the key when it is neither."""
    feats = info(root).get("features", {})
    if key not in feats:
        image_keys = [k for k, v in feats.items() if v.get("dtype") in ("video", "image")]
        raise DatasetError(f"{root}: no feature {key!r} (image features: {', '.join(image_keys) or 'none'})")
    dtype = str(feats[key].get("dtype"))
    if dtype not in ("video", "image"):
        raise DatasetError(f"{root}: feature {key!r} is {dtype}, not an image or video")
    return dtype


def episode_frames(root: Path, key: str, episode: dict[str, Any], start: int = 0) -> Generator[U8, None, None]:
    """The frames (H, W, 3) uint8 RGB of `key` in one episode (a row of episodes_table), in order, from
    frame `start` (videos seek there). Raises DatasetError when the stored frames do not cover the episode."""
    kind = storage(root, key)
    length = int(episode["length"])
    index = int(episode["episode_index"])
    if not 0 <= start < length:
        raise DatasetError(f"{root}: frame {start} is outside episode {index} ({length} frames)")
    it = _video_frames(root, key, episode, start) if kind == "video" else _image_frames(root, key, index, start)
    n = start
    for frame in it:
        if n == length:
            break
        yield frame
        n += 1
    if n != length:
        raise DatasetError(f"{root}: {key} of episode {index} has {n} frames, the episode has {length}")


def frame_at(root: Path, key: str, episode: dict[str, Any], index: int) -> U8:
    """One frame of an episode (decodes from the nearest keyframe only)."""
    it = episode_frames(root, key, episode, index)
    try:
        return next(it)
    finally:
        it.close()


def video_span(root: Path, key: str, ep: dict[str, Any]) -> tuple[Path, float]:
    """(the chunk mp4 that holds the episode's frames of `key`, the episode's first timestamp in it)."""
    chunk = ep.get(f"videos/{key}/chunk_index")
    file = ep.get(f"videos/{key}/file_index")
    begin = ep.get(f"videos/{key}/from_timestamp")
    if chunk is None or file is None or begin is None:
        raise DatasetError(f"{root}: episode {ep['episode_index']} has no video span for {key}")
    path = root / str(info(root)["video_path"]).format(video_key=key, chunk_index=int(chunk), file_index=int(file))
    return path, float(begin)


def stored_images(root: Path, key: str, index: int, start: int = 0) -> Iterator[tuple[Path, int, bytes]]:
    """(data file, frame index, encoded bytes) of an image feature's frames in one episode, as stored."""
    import pyarrow.parquet as pq

    for f in data_files(root):
        table = pq.read_table(f, columns=["episode_index", "frame_index", key],
                              filters=[("episode_index", "=", index)])
        if table.num_rows == 0:
            continue
        col = table.sort_by("frame_index").column(key)
        for i, cell in enumerate(col.slice(start).to_pylist(), start):
            data = cell.get("bytes") if isinstance(cell, dict) else None
            if data is None and isinstance(cell, dict) and cell.get("path"):
                data = (root / str(cell["path"])).read_bytes()
            if data is None:
                raise DatasetError(f"{f}: {key} of episode {index}, frame {i} holds no image")
            yield f, i, bytes(data)


def _video_frames(root: Path, key: str, ep: dict[str, Any], start: int) -> Iterator[U8]:
    import av

    path, begin = video_span(root, key, ep)
    fps = float(info(root).get("fps", 30))
    # Frames are matched by presentation time: the first at or after the wanted one (half a frame's slack).
    t0 = float(begin) + (start - 0.5) / fps
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            tb = stream.time_base or Fraction(1, 1)
            if t0 > 0:
                container.seek(int(max(0.0, t0) / tb), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if frame.pts is not None and float(frame.pts * tb) < t0:
                    continue
                yield np.asarray(frame.to_ndarray(format="rgb24"), dtype=np.uint8)
    except av.error.FFmpegError as err:
        raise DatasetError(f"{path}: cannot decode {key} of episode {ep['episode_index']}: {err}") from err


def _image_frames(root: Path, key: str, index: int, start: int) -> Iterator[U8]:
    import cv2

    for f, i, data in stored_images(root, key, index, start):
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{f}: {key} of episode {index}, frame {i} is not a decodable image")
        yield np.ascontiguousarray(img[..., ::-1])
