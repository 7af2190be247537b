"""The few places tactool touches lerobot internals, kept in one module.

- torchcodec needs the system FFmpeg libraries. Where they are missing, lerobot logs a multi-kilobyte
  traceback on every dataset it opens before it falls back to pyav. tactool probes torchcodec once, quietly,
  and passes the working backend explicitly, so that warning is never reached.
- lerobot's StreamingVideoEncoder drops a frame when an encoder queue is full; `dataset_class()` plugs in
  tactool's encoder (tactool/dataset/encoder.py), which blocks instead.
"""

from __future__ import annotations

import importlib
import logging
from functools import cache
from pathlib import Path
from typing import Any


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

    from tactool.dataset.encoder import blocking_encoder_class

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
