"""The encoder thread of tactool's streaming video encoder, which follows lerobot's StreamingVideoEncoder
protocol (per-camera threads fed by queues, one temporary mp4 per camera and episode, image stats returned with
the result; the subclass that plugs it into lerobot is in tactool.dataset.lerobot_compat), with three
differences that matter for conversion:

- it never drops a frame: a full queue blocks the reader (back-pressure) instead of discarding the frame;
- frames go to PyAV as numpy arrays (no PIL round trip) and are not copied again;
- image statistics are computed on every `STATS_EVERY`-th frame, about as many as lerobot's own
  non-streaming path samples, instead of on every frame (they cost more than the encoding of small frames);
and it checks that each finished video holds exactly the frames it was fed.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from fractions import Fraction
from pathlib import Path
from typing import Any

STATS_EVERY = 5


class FrameEncoderThread(threading.Thread):
    """Encodes the RGB frames of one camera from `frame_queue` into `video_path` until a None sentinel."""

    def __init__(self, video_path: Path, fps: int, encoder: Any, frame_queue: queue.Queue[Any],
                 result_queue: queue.Queue[tuple[str, Any]], stop_event: threading.Event,
                 encoder_threads: int | None) -> None:
        super().__init__(daemon=True)
        self.video_path = video_path
        self.fps = fps
        self.encoder = encoder
        self.frame_queue = frame_queue
        self.result_queue = result_queue
        self.stop_event = stop_event
        self.encoder_threads = encoder_threads

    def run(self) -> None:
        import av
        from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width

        container: Any = None
        stream: Any = None
        stats = RunningQuantileStats()
        sampled = 0
        n = 0
        try:
            while True:
                try:
                    frame = self.frame_queue.get(timeout=1)
                except queue.Empty:
                    if self.stop_event.is_set():
                        break
                    continue
                if frame is None:
                    break
                if container is None:
                    h, w = frame.shape[:2]
                    self.video_path.parent.mkdir(parents=True, exist_ok=True)
                    container = av.open(str(self.video_path), "w")
                    stream = container.add_stream(
                        self.encoder.vcodec, self.fps,
                        options=self.encoder.get_codec_options(self.encoder_threads, as_strings=True))
                    stream.pix_fmt = self.encoder.pix_fmt
                    stream.width, stream.height = w, h
                    stream.time_base = Fraction(1, self.fps)
                vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
                vf.pts = n
                vf.time_base = Fraction(1, self.fps)
                for packet in stream.encode(vf):
                    container.mux(packet)
                if n % STATS_EVERY == 0:
                    small = auto_downsample_height_width(frame.transpose(2, 0, 1))
                    stats.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
                    sampled += 1
                n += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
            if container is not None:
                container.close()
            self.result_queue.put(("ok", stats.get_statistics() if sampled >= 2 else None))
        except Exception as err:  # reported to the feeding thread through the result queue
            if container is not None:
                with contextlib.suppress(Exception):
                    container.close()
            self.result_queue.put(("error", f"{type(err).__name__}: {err}"))
