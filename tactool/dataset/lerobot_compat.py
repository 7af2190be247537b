"""The one boundary with lerobot's internals: every private lerobot name tactool relies on is used here and
nowhere else, and listed in PRIVATE_NAMES, which tests/test_lerobot_contract.py checks against the installed
lerobot, so an upgrade that moves one fails in CI rather than in a user's overnight conversion.

- torchcodec needs the system FFmpeg libraries. Where they are missing, lerobot logs a multi-kilobyte
  traceback on every dataset it opens before it falls back to pyav. tactool probes torchcodec once, quietly,
  and passes the working backend explicitly, so that warning is never reached.
- lerobot's StreamingVideoEncoder drops a frame when an encoder queue is full; `dataset_class()` plugs in
  tactool's encoder (the thread in tactool/dataset/encoder.py, the subclass here), which blocks instead.
- The frames buffered for the episode being recorded (`buffered_frames`), and the re-encoding of kept frame
  ranges of a video (`keep_frame_ranges`, lerobot's own segment re-encoder).
"""

from __future__ import annotations

import importlib
import logging
import queue
import tempfile
import threading
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

# (module, object, attribute): what tactool uses of lerobot that lerobot does not export as public
PRIVATE_NAMES: tuple[tuple[str, str, str], ...] = (
    ("lerobot.datasets.lerobot_dataset", "LeRobotDataset", "_build_streaming_encoder"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_episode_active"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_dropped_frames"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_rgb_encoder"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_encoder_threads"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_frame_queues"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_result_queues"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_threads"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_stop_events"),
    ("lerobot.datasets.video_utils", "StreamingVideoEncoder", "_video_paths"),
    ("lerobot.datasets.dataset_tools", "", "_keep_episodes_from_video_with_av"),
)


class _TorchcodecNoise(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "torchcodec" not in record.getMessage()


@cache
def video_backend() -> str:
    """'torchcodec' where it loads, else 'pyav' (what lerobot would pick, without its traceback)."""
    logging.getLogger("lerobot.utils.import_utils").addFilter(_TorchcodecNoise())
    try:
        importlib.import_module("torchcodec")
    except (ImportError, OSError, RuntimeError):
        return "pyav"
    return "torchcodec"


def quiet_encoders() -> None:
    """Keep the codecs' and muxer's informational chatter (SVT-AV1 banners, "Starting second pass" of the
    mp4 muxer, datasets' map bars) off the terminal; errors still reach it."""
    import os

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 reads it when an encoder starts: 1 = errors only
    _ffmpeg_log_level_error()
    from datasets.utils import disable_progress_bars

    disable_progress_bars()


@cache
def _ffmpeg_log_level_error() -> None:
    """lerobot hands libav's logging back to FFmpeg's own callback (restore_default_callback), which prints
    at INFO; PyAV has no setter for FFmpeg's level, so set it on the libavutil that PyAV loaded."""
    import ctypes
    from pathlib import Path as _P

    import av

    libs = sorted((_P(av.__file__).parent.parent / "av.libs").glob("libavutil*.so*"))
    try:
        lib = ctypes.CDLL(str(libs[0])) if libs else ctypes.CDLL("libavutil.so")
        lib.av_log_set_level(16)  # AV_LOG_ERROR
    except (OSError, AttributeError):
        pass  # an unusual PyAV build: the chatter stays, nothing breaks


def lerobot_version() -> str:
    from importlib.metadata import version

    return version("lerobot")


def dataset_class() -> Any:
    """LeRobotDataset whose streaming encoder never drops a frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    encoder_cls = blocking_encoder_class()

    class TactoolLeRobotDataset(LeRobotDataset):
        @staticmethod
        def _build_streaming_encoder(fps: int, rgb_encoder: Any, depth_encoder: Any, encoder_queue_maxsize: int,
                                     encoder_threads: int | None) -> Any:
            return encoder_cls(fps=fps, rgb_encoder=rgb_encoder, depth_encoder=depth_encoder,
                               queue_maxsize=encoder_queue_maxsize, encoder_threads=encoder_threads)

    return TactoolLeRobotDataset


def open_dataset(root: Path, episodes: list[int] | None = None) -> Any:
    """LeRobotDataset for reading a local dataset, with the quiet video backend."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(f"local/{root.name}", root=root, episodes=episodes, video_backend=video_backend())


def buffered_frames(ds: Any) -> int:
    """Frames added to the episode a dataset writer is recording (lerobot's episode buffer)."""
    return int(ds.writer.episode_buffer["size"])


def keep_frame_ranges(src: Path, dst: Path, ranges: list[tuple[int, int]], fps: float, encoder: Any) -> None:
    """Re-encode the frame ranges [a, b) of the video `src` into `dst` with `encoder` (a VideoEncoderConfig)."""
    from lerobot.datasets.dataset_tools import _keep_episodes_from_video_with_av

    _keep_episodes_from_video_with_av(src, dst, ranges, fps, encoder)


@cache
def blocking_encoder_class() -> Any:
    """lerobot's StreamingVideoEncoder with tactool's encoder threads: a full queue blocks instead of
    dropping the frame, and each finished video's frame count is checked. It sets the private attributes
    that lerobot's own start_episode sets (PRIVATE_NAMES), so lerobot's finish and cancel work unchanged."""
    import av
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    from tactool.dataset.encoder import FrameEncoderThread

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
            fed = dict(self.fed)
            results: dict[str, tuple[Path, dict[str, Any] | None]] = super().finish_episode()
            for key, (path, _stats) in results.items():
                with av.open(str(path)) as c:
                    frames = c.streams.video[0].frames
                if frames != fed[key]:
                    raise RuntimeError(f"video of {key} holds {frames} frames, {fed[key]} were written")
            return results

    return BlockingStreamingEncoder
