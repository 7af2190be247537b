"""Round trips: synth -> convert -> lerobot's LeRobotDataset, for every container format."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from tactool.convert import ConvertOptions, convert
from tactool.dataset.lerobot_compat import open_dataset
from tactool.dataset.writer import WriterOptions
from tactool.errors import TactoolError
from tactool.synth import FORMATS, SynthConfig, write_logs
from tests import rawlog
from tests.helpers import schema, video_frames

STATE_KEYS = {"observation.images.third_person": "video", "observation.images.wrist": "video",
              "observation.tactile.left": "video", "observation.tactile.right": "video",
              "observation.state": "float32", "action": "float32", "observation.contact.delta": "float32",
              "observation.contact.rho": "float32", "observation.contact.gate": "float32",
              "teleop.spacemouse": "float32"}


def _convert(tmp_path: Path, fmt: str, episodes: int = 2, seconds: float = 2.0, **writer: object) -> Path:
    logs = write_logs(tmp_path / "logs", SynthConfig(format=fmt, episodes=episodes, seconds=seconds,
                                                     scale=0.25, seed=3))
    out = tmp_path / "ds"
    res = convert(logs, out, ConvertOptions(writer=WriterOptions(**writer)))  # type: ignore[arg-type]
    assert res.rejected == [] and res.out == out
    return out


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip(tmp_path: Path, fmt: str) -> None:
    out = _convert(tmp_path, fmt)
    ds = open_dataset(out)
    assert ds.meta.total_episodes == 2
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["robot_type"] == "franka"
    for key, dtype in STATE_KEYS.items():
        assert info["features"][key]["dtype"] == dtype, key
    assert tuple(info["features"]["observation.tactile.left"]["shape"]) == (175, 100, 3)
    assert tuple(info["features"]["observation.images.wrist"]["shape"]) == (120, 160, 3)

    hf = ds.hf_dataset.with_format("numpy")
    ep_idx = np.asarray(hf["episode_index"])
    fi = np.asarray(hf["frame_index"])
    ts = np.asarray(hf["timestamp"], dtype=np.float64)
    np.testing.assert_allclose(ts, fi / 30.0, atol=1e-4)

    # every video holds exactly as many frames as its episodes have rows
    for key in ds.meta.video_keys:
        files = sorted((out / "videos" / key).rglob("*.mp4"))
        assert sum(len(video_frames(f)) for f in files) == len(hf), key
    # last frame of each episode decodes through lerobot
    for e in range(2):
        item = ds[int(np.flatnonzero(ep_idx == e)[-1])]
        assert item["observation.tactile.right"].shape == (3, 175, 100)

    logs = sorted((tmp_path / "logs").iterdir())
    rho_all = np.asarray(hf["observation.contact.rho"], dtype=np.float64).reshape(-1)
    gate_all = np.asarray(hf["observation.contact.gate"], dtype=np.float64).reshape(-1)
    state_all = np.asarray(hf["observation.state"], dtype=np.float64)
    action_all = np.asarray(hf["action"], dtype=np.float64)
    for e, log in enumerate(logs):
        meta = json.loads((out / "meta" / "tactool" / "episodes" / f"episode_{e:06d}.json").read_text())
        n = meta["length"]
        assert n == int((ep_idx == e).sum())
        grid = meta["grid_start_ns"] + (np.arange(n, dtype=np.int64) * 1_000_000_000) // 30
        raw = rawlog.read(log, fmt)
        frames, index = {}, {}
        for side, topic in rawlog.TAC.items():
            times = np.array([t for t, _ in raw[topic]], dtype=np.int64)
            index[side] = rawlog.nearest_index(times, grid)
            frames[side] = [raw[topic][i][1] for i in index[side]]
        rho = rawlog.reference_rho(frames["left"], frames["right"], index["left"], index["right"])
        np.testing.assert_allclose(rho_all[ep_idx == e], rho, atol=1e-6)
        assert rho_all[ep_idx == e][0] == 0.0
        np.testing.assert_allclose(gate_all[ep_idx == e], rawlog.reference_gate(rho), atol=1e-5)
        qt = np.array([t for t, _ in raw[rawlog.FRANKA]], dtype=np.int64)
        qv = np.stack([q for _, q in raw[rawlog.FRANKA]])
        q_ref = np.stack([np.interp(grid, qt, qv[:, j]) for j in range(7)], axis=1)
        np.testing.assert_allclose(state_all[ep_idx == e][:, :7], q_ref, atol=1e-5)
        # ee-next: the action is the next frame's end-effector pose (the last frame holds its own)
        st = state_all[ep_idx == e]
        act = action_all[ep_idx == e]
        np.testing.assert_allclose(act[:-1, :6], st[1:, 8:14], atol=1e-6)
        np.testing.assert_allclose(act[-1, :6], st[-1, 8:14], atol=1e-6)
        assert set(np.unique(act[:, 6])) <= {0.0, 1.0}  # latched gripper command from the buttons

    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    jsonschema.validate(man, schema("manifest"))
    for f in sorted((out / "meta" / "tactool" / "episodes").glob("*.json")):
        jsonschema.validate(json.loads(f.read_text()), schema("episode"))
    assert [s["episode_index"] for s in man["sources"]] == [0, 1]
    assert all(len(s["sha256"]) == 64 and s["size_bytes"] > 0 for s in man["sources"])
    assert man["gate"]["params"]["m"] == 0.002


def test_compressed_cameras(tmp_path: Path) -> None:
    logs = write_logs(tmp_path / "logs", SynthConfig(format="rosbag2-mcap", episodes=1, seconds=1.0, scale=0.25,
                                                     compressed=True))
    res = convert(logs, tmp_path / "ds", ConvertOptions())
    assert res.rejected == []
    ep = res.episodes[0]
    assert ep["streams"]["third_person"]["msgtype"] == "sensor_msgs/msg/CompressedImage"
    ds = open_dataset(tmp_path / "ds")
    assert ds[ep["length"] - 1]["observation.images.third_person"].shape == (3, 120, 160)


def test_lossless_tactile_storage(tmp_path: Path) -> None:
    out = _convert(tmp_path, "mcap", episodes=1, seconds=1.0, tactile_storage="image")
    ds = open_dataset(out)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.tactile.left"]["dtype"] == "image"
    log = sorted((tmp_path / "logs").iterdir())[0]
    raw = rawlog.read(log, "mcap")
    meta = json.loads((out / "meta" / "tactool" / "episodes" / "episode_000000.json").read_text())
    grid = meta["grid_start_ns"] + (np.arange(meta["length"], dtype=np.int64) * 1_000_000_000) // 30
    times = np.array([t for t, _ in raw[rawlog.TAC["left"]]], dtype=np.int64)
    i = rawlog.nearest_index(times, grid)
    for k in (0, meta["length"] - 1):
        img = (ds[k]["observation.tactile.left"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(img, raw[rawlog.TAC["left"]][i[k]][1])  # bit-exact


def test_never_overwrites(tmp_path: Path) -> None:
    out = _convert(tmp_path, "mcap", episodes=1, seconds=1.0)
    before = sorted(p.name for p in out.rglob("*"))
    logs = sorted((tmp_path / "logs").iterdir())
    with pytest.raises(TactoolError, match="already exists"):
        convert(logs, out, ConvertOptions())
    assert sorted(p.name for p in out.rglob("*")) == before
    res = convert(logs, out, ConvertOptions(writer=WriterOptions(overwrite=True)))
    assert res.out == out and not list(tmp_path.glob(".ds.tactool-*"))


def test_bad_log_rejected_others_convert(tmp_path: Path) -> None:
    logs = write_logs(tmp_path / "logs", SynthConfig(format="mcap", episodes=2, seconds=1.0, scale=0.25))
    bad = tmp_path / "logs" / "broken.mcap"
    data = logs[1].read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    res = convert([logs[0], bad, logs[1]], tmp_path / "ds", ConvertOptions())
    assert res.out is not None and len(res.episodes) == 2
    assert len(res.rejected) == 1 and "broken.mcap" in res.rejected[0]["error"]
    man = json.loads((tmp_path / "ds" / "meta" / "tactool" / "manifest.json").read_text())
    assert man["rejected"][0]["path"].endswith("broken.mcap")


def test_all_bad_writes_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "empty.mcap"
    bad.write_bytes(b"")
    res = convert([bad], tmp_path / "ds", ConvertOptions())
    assert res.out is None and len(res.rejected) == 1 and "empty.mcap" in res.rejected[0]["error"]
    assert not (tmp_path / "ds").exists() and not list(tmp_path.glob(".ds*"))


def test_proprioception_only_log(tmp_path: Path) -> None:
    """A log with joint states and nothing else becomes a dataset of state and action rows, no videos."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from tactool.core.kinematics import Q_HOME, panda_fk

    store = get_typestore(Stores.ROS1_NOETIC)
    js = store.types["sensor_msgs/msg/JointState"]
    hdr = store.types["std_msgs/msg/Header"]
    tm = store.types["builtin_interfaces/msg/Time"]
    bag = tmp_path / "arm.bag"
    t0 = 1_700_000_000 * 10**9
    qs = []
    with Writer(bag) as w:
        conn = w.add_connection("/joint_states", js.__msgtype__, typestore=store)
        for i in range(100):  # 100 Hz for 1 s
            t = t0 + i * 10_000_000
            q = Q_HOME + 0.002 * i
            qs.append((t, q))
            msg = js(header=hdr(seq=i, stamp=tm(sec=t // 10**9, nanosec=t % 10**9), frame_id=""),
                     name=[f"panda_joint{j}" for j in range(1, 8)], position=q, velocity=np.zeros(7),
                     effort=np.zeros(7))
            w.write(conn, t, store.serialize_ros1(msg, js.__msgtype__))
    res = convert([bag], tmp_path / "ds", ConvertOptions())
    assert res.rejected == [] and res.frames == 30
    ds = open_dataset(tmp_path / "ds")
    assert ds.meta.video_keys == [] and ds.meta.total_frames == 30
    st = np.asarray(ds.hf_dataset.with_format("numpy")["observation.state"], dtype=np.float64)
    meta = res.episodes[0]
    grid = meta["grid_start_ns"] + (np.arange(30, dtype=np.int64) * 1_000_000_000) // 30
    q_t = np.array([x for x, _ in qs])
    q_ref = np.stack([np.interp(grid, q_t, np.stack([q for _, q in qs])[:, j]) for j in range(7)], axis=1)
    np.testing.assert_allclose(st[:, :7], q_ref, atol=1e-5)
    np.testing.assert_allclose(st[0, 8:11], panda_fk(q_ref[0])[:3, 3], atol=1e-5)  # pose by forward kinematics
    assert "end-effector pose from Panda forward kinematics" in meta["notes"]


def test_index_stats_describe_the_dataset(small_dataset: Path) -> None:
    """Episodes are written as one-episode shards; the merged stats of the index columns must be the
    dataset's, not the shards' (episode 0, rows from 0)."""
    stats = json.loads((small_dataset / "meta" / "stats.json").read_text())
    info = json.loads((small_dataset / "meta" / "info.json").read_text())
    assert stats["episode_index"]["max"] == [info["total_episodes"] - 1]
    assert stats["index"]["max"] == [info["total_frames"] - 1]
    assert stats["index"]["count"] == [info["total_frames"]]
