"""tactool's streaming video encoder: lerobot's StreamingVideoEncoder protocol (per-camera threads fed by
queues, one temporary mp4 per camera and episode, image stats returned with the result), with three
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
import tempfile
import threading
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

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


def blocking_encoder_class() -> Any:
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    class BlockingStreamingEncoder(StreamingVideoEncoder):
        fed: dict[str, int]
        _episode_active: bool

        def start_episode(self, video_keys: list[str], temp_dir: Path,
                          depth_video_keys: list[str] | None = None) -> None:
            if depth_video_keys:
                raise ValueError("tactool's video encoder handles RGB cameras only")
            if self._episode_active:
                self.cancel_episode()
            self._dropped_frames.clear()
            self.fed = {}
            for key in video_keys:
                fq: queue.Queue[Any] = queue.Queue(maxsize=self.queue_maxsize)
                rq: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=1)
                stop = threading.Event()
                path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
                th = FrameEncoderThread(path, self.fps, self._rgb_encoder, fq, rq, stop, self._encoder_threads)
                th.start()
                self._frame_queues[key] = fq
                self._result_queues[key] = rq
                self._threads[key] = th
                self._stop_events[key] = stop
                self._video_paths[key] = path
                self.fed[key] = 0
            self._episode_active = True

        def feed_frame(self, video_key: str, image: np.ndarray) -> None:
            thread = self._threads[video_key]
            q = self._frame_queues[video_key]
            while True:
                if not thread.is_alive():
                    raise RuntimeError(f"video encoder for {video_key} stopped: {self._error(video_key)}")
                try:
                    # No copy: tactool hands over a fresh array per decoded frame and never mutates it.
                    q.put(image, timeout=0.5)
                    break
                except queue.Full:
                    continue
            self.fed[video_key] += 1

        def _error(self, video_key: str) -> str:
            try:
                status, msg = self._result_queues[video_key].get_nowait()
            except queue.Empty:
                return "no error reported"
            return str(msg) if status == "error" else "exited early"

        def finish_episode(self) -> dict[str, tuple[Path, dict[str, Any] | None]]:
            import av

            fed = dict(self.fed)
            results: dict[str, tuple[Path, dict[str, Any] | None]] = super().finish_episode()
            for key, (path, _stats) in results.items():
                with av.open(str(path)) as c:
                    frames = c.streams.video[0].frames
                if frames != fed[key]:
                    raise RuntimeError(f"video of {key} holds {frames} frames, {fed[key]} were written")
            return results

    return BlockingStreamingEncoder
