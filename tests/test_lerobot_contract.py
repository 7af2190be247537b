"""The contract with the installed lerobot: the private names tactool relies on (all of them used in
tactool.dataset.lerobot_compat alone) still exist with the shape tactool expects, and tactool's layout agrees
with lerobot's own constants. A lerobot upgrade that breaks one fails here."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import numpy as np
import pytest

from tactool.dataset import layout, lerobot_compat


@pytest.mark.parametrize(("module", "owner", "name"), lerobot_compat.PRIVATE_NAMES)
def test_private_names_exist(module: str, owner: str, name: str) -> None:
    mod = importlib.import_module(module)
    if not owner:
        assert callable(getattr(mod, name, None)), f"{module}.{name} is gone"
        return
    cls = getattr(mod, owner)
    if name in vars(cls) or hasattr(cls, name):
        return
    from lerobot.configs.video import rgb_encoder_defaults

    obj = cls(fps=30, rgb_encoder=rgb_encoder_defaults())  # attributes set by __init__ (StreamingVideoEncoder)
    assert hasattr(obj, name), f"{module}.{owner} no longer sets {name}"


def test_private_signatures() -> None:
    from lerobot.datasets.dataset_tools import _keep_episodes_from_video_with_av
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    build = inspect.getattr_static(LeRobotDataset, "_build_streaming_encoder")
    assert isinstance(build, staticmethod)
    assert list(inspect.signature(build.__func__).parameters) == [
        "fps", "rgb_encoder", "depth_encoder", "encoder_queue_maxsize", "encoder_threads"]
    assert list(inspect.signature(_keep_episodes_from_video_with_av).parameters)[:5] == [
        "input_path", "output_path", "episodes_to_keep", "fps", "video_encoder"]
    # the encoder subclass overrides these and calls lerobot's finish_episode and cancel_episode
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    for method in ("start_episode", "feed_frame", "finish_episode", "cancel_episode"):
        assert callable(getattr(StreamingVideoEncoder, method, None)), method


def test_episode_buffer_and_blocking_encoder(tmp_path: Path) -> None:
    """A real lerobot writer with tactool's encoder plugged in: frames are counted in lerobot's episode buffer,
    the encoder is tactool's, and the saved episode holds every frame."""
    lerobot_compat.quiet_encoders()
    img = {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]}
    feats = {"observation.images.cam": img, "x": {"dtype": "float32", "shape": (1,), "names": ["x"]}}
    ds = lerobot_compat.dataset_class().create(repo_id="local/contract", fps=30, features=feats,
                                               root=tmp_path / "ds", use_videos=True, streaming_encoding=True,
                                               video_backend=lerobot_compat.video_backend())
    rng = np.random.default_rng(0)
    for _ in range(5):
        ds.add_frame({"observation.images.cam": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
                      "x": np.zeros(1, np.float32), "task": "t"})
    assert lerobot_compat.buffered_frames(ds) == 5
    assert type(ds.writer._streaming_encoder) is lerobot_compat.blocking_encoder_class()  # tactool's, plugged in
    ds.save_episode()
    ds.finalize()
    back = lerobot_compat.open_dataset(tmp_path / "ds")
    assert back.num_frames == 5


def test_layout_matches_lerobot() -> None:
    from lerobot.datasets import utils
    from lerobot.datasets.feature_utils import DEFAULT_FEATURES

    assert layout.INFO == utils.INFO_PATH
    assert layout.STATS == utils.STATS_PATH
    assert layout.TASKS == utils.DEFAULT_TASKS_PATH
    assert layout.DATA_DIR == utils.DATA_DIR
    assert layout.EPISODES_DIR == utils.EPISODES_DIR
    assert layout.VIDEOS_DIR == utils.VIDEO_DIR
    assert utils.DEFAULT_IMAGE_PATH.startswith(layout.IMAGES_DIR + "/")
    assert tuple(DEFAULT_FEATURES) == layout.INDEX_COLUMNS


def test_split_codec_round_trips() -> None:
    for episodes in ([0, 1, 2], [0, 2, 3, 7], [5], []):
        assert layout.decode_split(layout.encode_split(episodes)) == episodes
    assert layout.encode_split([3, 0, 1, 5, 6]) == "0:2,3:4,5:7"
    assert layout.decode_split("0:2, 4 ,6:8") == [0, 1, 4, 6, 7]  # lerobot's form, single indices, spaces
    for bad in ("a:3", "3:", "4:2"):
        with pytest.raises(ValueError, match=repr(bad.strip())):
            layout.decode_split(bad)
