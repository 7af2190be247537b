"""Video files of a curated dataset: kept as they are, with each kept episode pointing at its span.

LeRobot v3.0 packs many episodes into one mp4 and locates each by videos/<key>/from_timestamp and
to_timestamp. Dropping an episode or cutting its head and tail therefore needs no decoding at all: the file is
hardlinked (copied across filesystems) and the spans move. lerobot's decoders seek to the keyframe before a
span's first timestamp and decode forward, so a span that starts between keyframes still yields exactly its
frames. What no episode points at stays in the file as dead bytes; `compact` re-encodes such files with the
dataset's own encoder settings (lerobot's segment re-encoder), which is lossy, and is reported as such.
"""

from __future__ import annotations

import itertools
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactool.curate.source import Source
from tactool.errors import DatasetError


@dataclass(frozen=True)
class Span:
    """One kept episode: source episode, its frame range [start, stop), and its new index."""

    source: int
    start: int
    stop: int
    new: int

    @property
    def n(self) -> int:
        return self.stop - self.start


@dataclass
class Placement:
    # new episode -> key -> (chunk, file, from_timestamp, to_timestamp)
    spans: dict[int, dict[str, tuple[int, int, float, float]]] = field(default_factory=dict)
    files: int = 0  # video files in the result
    linked: int = 0
    copied: int = 0
    reencoded: list[str] = field(default_factory=list)  # relative paths of re-encoded files
    dropped_files: int = 0  # source files no kept episode uses
    dead_frames: dict[str, int] = field(default_factory=dict)  # per key: frames in kept files no episode uses
    fps: float = 30.0

    @property
    def dead_seconds(self) -> float:
        """Video time no episode points at, per camera (the worst camera's)."""
        return max(self.dead_frames.values(), default=0) / self.fps


def video_path(src: Source, key: str, chunk: int, file: int) -> str:
    return str(src.info["video_path"]).format(video_key=key, chunk_index=chunk, file_index=file)


def frame_count(path: Path) -> int:
    import av

    n = 0
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            n = int(s.frames) if s.frames else sum(1 for packet in c.demux(s) if packet.size)
    except (av.error.FFmpegError, IndexError) as err:
        raise DatasetError(f"{path}: cannot read the video: {err}") from err
    return n


def place(src: Source, dst: Path, spans: list[Span], *, compact: bool) -> Placement:
    """Put the videos the kept episodes use into `dst` and work out every kept episode's spans."""
    out = Placement(spans={s.new: {} for s in spans}, fps=src.fps)
    fps = src.fps
    for key in src.video_keys():
        by_file: dict[tuple[int, int], list[Span]] = {}
        for s in spans:
            row = src.episodes[s.source]
            loc = (int(row[f"videos/{key}/chunk_index"]), int(row[f"videos/{key}/file_index"]))
            by_file.setdefault(loc, []).append(s)
        used = set(by_file)
        every = {(int(r[f"videos/{key}/chunk_index"]), int(r[f"videos/{key}/file_index"])) for r in src.episodes}
        out.dropped_files += len(every - used)
        for (chunk, file), members in sorted(by_file.items()):
            rel = video_path(src, key, chunk, file)
            s_path, d_path = src.root / rel, dst / rel
            if not s_path.is_file():
                raise DatasetError(f"{s_path}: missing (episode {members[0].source}, {key})")
            total = frame_count(s_path)
            kept = sum(m.n for m in members)
            d_path.parent.mkdir(parents=True, exist_ok=True)
            if compact and kept < total:
                _reencode(src, key, s_path, d_path, members, out)
                out.reencoded.append(rel)
            else:
                _link(s_path, d_path, out)
                for m in members:
                    row = src.episodes[m.source]
                    begin = float(row[f"videos/{key}/from_timestamp"]) + m.start / fps
                    out.spans[m.new][key] = (chunk, file, begin, begin + m.n / fps)
                out.dead_frames[key] = out.dead_frames.get(key, 0) + total - kept
            out.files += 1
    return out


def _link(s: Path, d: Path, out: Placement) -> None:
    try:
        os.link(s, d)
        out.linked += 1
    except OSError:  # another filesystem, or one without hardlinks
        shutil.copy2(s, d)
        out.copied += 1


def _reencode(src: Source, key: str, s_path: Path, d_path: Path, members: list[Span], out: Placement) -> None:
    """The kept frame ranges of one file, re-encoded into a new file with the dataset's encoder settings."""
    from lerobot.configs import encoder_config_from_video_info

    from tactool.dataset.lerobot_compat import keep_frame_ranges, quiet_encoders

    quiet_encoders()  # SVT-AV1's banner and the muxer's notes are not for the terminal
    fps = src.fps
    ranges = []
    for m in members:
        first = round(float(src.episodes[m.source][f"videos/{key}/from_timestamp"]) * fps) + m.start
        ranges.append((first, first + m.n, m))
    ranges.sort(key=lambda r: r[0])
    for (_, b, m1), (a, _, m2) in itertools.pairwise(ranges):
        if a < b:
            raise DatasetError(f"{s_path}: episodes {m1.source} and {m2.source} overlap in {key}")
    encoder = encoder_config_from_video_info(src.info["features"][key].get("info"))
    try:
        keep_frame_ranges(s_path, d_path, [(a, b) for a, b, _ in ranges], fps, encoder)
    except (ValueError, OSError) as err:
        raise DatasetError(f"{s_path}: cannot re-encode {key}: {err}") from err
    written = frame_count(d_path)
    want = sum(m.n for m in members)
    if written != want:
        raise DatasetError(f"{d_path}: re-encoding {key} wrote {written} frames, the kept episodes have {want}")
    chunk = int(src.episodes[members[0].source][f"videos/{key}/chunk_index"])
    file = int(src.episodes[members[0].source][f"videos/{key}/file_index"])
    t = 0.0
    for _, _, m in ranges:
        out.spans[m.new][key] = (chunk, file, t, t + m.n / fps)
        t += m.n / fps


def video_stats(src: Source, key: str, span: Span) -> dict[str, Any]:
    """Per-episode image stats of a cut episode's video frames, as tactool's encoder computes them while
    recording (every STATS_EVERY-th frame, downsampled as lerobot does), in lerobot's (C, 1, 1) layout."""
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width

    from tactool.dataset.encoder import STATS_EVERY
    from tactool.dataset.frames import episode_frames

    stats = RunningQuantileStats()
    it = episode_frames(src.root, key, src.episodes[span.source], span.start)
    try:
        for i, frame in enumerate(it):
            if i == span.n:
                break
            if i % STATS_EVERY == 0:
                small = auto_downsample_height_width(frame.transpose(2, 0, 1))
                stats.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
    finally:
        it.close()
    raw = stats.get_statistics()
    return {k: v if k == "count" else np.squeeze(np.asarray(v).reshape(1, -1, 1, 1) / 255.0, axis=0)
            for k, v in raw.items()}


def image_stats(frames: list[np.ndarray]) -> dict[str, Any]:
    """Per-episode image stats of stored (PNG) frames, as lerobot's compute_episode_stats computes them from
    its sampled frames: `frames` are those samples, (C, H, W) uint8, already downsampled."""
    from lerobot.datasets.compute_stats import DEFAULT_QUANTILES, get_feature_stats

    arr = np.stack(frames)
    st = get_feature_stats(arr, axis=(0, 2, 3), keepdims=True, quantile_list=DEFAULT_QUANTILES)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in st.items()}
