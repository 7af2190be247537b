"""tactool's streaming encoder never drops a frame, even when its queue is much smaller than the burst."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tactool.dataset.lerobot_compat import blocking_encoder_class
from tests.helpers import video_frames


def test_full_queue_blocks_instead_of_dropping(tmp_path: Path) -> None:
    from lerobot.configs.video import rgb_encoder_defaults

    enc = blocking_encoder_class()(fps=30, rgb_encoder=rgb_encoder_defaults(), queue_maxsize=1, encoder_threads=1)
    enc.start_episode(["observation.images.cam"], tmp_path)
    rng = np.random.default_rng(0)
    n = 45
    for _ in range(n):  # fed as fast as possible: a queue of 1 is full almost every time
        enc.feed_frame("observation.images.cam", rng.integers(0, 256, (96, 128, 3), dtype=np.uint8))
    results = enc.finish_episode()
    path, stats = results["observation.images.cam"]
    assert len(video_frames(path)) == n
    assert stats is not None and stats["mean"].shape == (3,)


def test_unknown_codec_is_a_clear_error(tmp_path: Path) -> None:
    from tactool.convert import ConvertOptions, convert
    from tactool.dataset.writer import WriterOptions
    from tactool.errors import TactoolError
    from tactool.synth import SynthConfig, write_logs

    logs = write_logs(tmp_path / "logs", SynthConfig(episodes=1, seconds=0.5, scale=0.1))
    with pytest.raises(TactoolError, match="no-such-codec"):  # before any log is read
        convert(logs, tmp_path / "ds", ConvertOptions(writer=WriterOptions(vcodec="no-such-codec")))
    assert not (tmp_path / "ds").exists() and not list(tmp_path.glob(".ds*"))
