"""The synthetic writer: every format opens in the real third-party readers with the rig's topics, types,
rates and timing; content is deterministic; the tactile frames reproduce the paper's gate statistics."""

from __future__ import annotations

import hashlib
import itertools
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from tactool.core.gate import frame_delta, gate
from tactool.core.kinematics import panda_fk
from tactool.synth import FORMATS, TASKS, SynthConfig, episode_truth, write_logs
from tests.helpers import imdecode, imread

SECONDS = 3.0
SCALE = 0.25
CAM = ("/camera_third/color/image_raw", "/camera_wrist/color/image_raw")
TAC = ("/xense/left/rectify", "/xense/right/rectify")
FRANKA = "/franka_state_controller/franka_states"
TYPES = {
    CAM[0]: "sensor_msgs/msg/Image", CAM[1]: "sensor_msgs/msg/Image",
    TAC[0]: "sensor_msgs/msg/Image", TAC[1]: "sensor_msgs/msg/Image",
    FRANKA: "franka_msgs/msg/FrankaState",
    "/franka_state_controller/joint_states": "sensor_msgs/msg/JointState",
    "/franka_gripper/joint_states": "sensor_msgs/msg/JointState",
    "/spacenav/twist": "geometry_msgs/msg/Twist", "/spacenav/joy": "sensor_msgs/msg/Joy",
    "/task": "std_msgs/msg/String",
}
BAGS = ("rosbag1", "rosbag2-sqlite3", "rosbag2-mcap")


Msgs = dict[str, list[tuple[int, str, Any]]]  # topic -> [(log time ns, msgtype, decoded message)]


def read_log(path: Path, fmt: str, topics: set[str] | None = None) -> Msgs:
    """All messages through the real readers: rosbags' AnyReader (definitions from the bag itself) for bags,
    mcap's reader with mcap_ros2's decoder for MCAP."""
    out: Msgs = defaultdict(list)
    if fmt in BAGS:
        from rosbags.highlevel import AnyReader

        with AnyReader([path]) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for con, t, raw in reader.messages(connections=conns):
                out[con.topic].append((t, con.msgtype, reader.deserialize(raw, con.msgtype)))
    else:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with path.open("rb") as fh:
            mcap_reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            wanted = None if topics is None else list(topics)
            for schema, ch, msg, dec in mcap_reader.iter_decoded_messages(topics=wanted):
                out[ch.topic].append((msg.log_time, schema.name if schema else "", dec))
    return out


def stamp(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def image(msg: Any) -> np.ndarray:
    data = np.frombuffer(bytes(msg.data), np.uint8)
    return data.reshape(msg.height, msg.step)[:, : msg.width * 3].reshape(msg.height, msg.width, 3)


def content_hash(msgs: Msgs) -> str:
    """Hash of every decoded message field (repr of the message object) and its log time."""
    h = hashlib.sha256()
    for topic in sorted(msgs):
        for t, _, m in msgs[topic]:
            h.update(f"{topic} {t} ".encode())
            data = getattr(m, "data", None)
            if isinstance(data, np.ndarray | bytes | list) and len(data) > 64:
                h.update(bytes(np.asarray(data, np.uint8)) if not isinstance(data, bytes) else data)
                h.update(repr({k: v for k, v in vars(m).items() if k != "data"}).encode())
            else:
                h.update(repr(m).encode())
    return h.hexdigest()


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for fmt in FORMATS:
        (path,) = write_logs(tmp_path_factory.mktemp(fmt), SynthConfig(format=fmt, seconds=SECONDS, scale=SCALE))
        out[fmt] = path
    return out


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "folder"])
def test_topics_types_counts(logs: dict[str, Path], fmt: str) -> None:
    path = logs[fmt]
    assert path.name == ("episode_000000.bag" if fmt == "rosbag1" else "episode_000000.mcap" if fmt == "mcap"
                         else "episode_000000")
    msgs = read_log(path, fmt)
    assert {t: msgs[t][0][1] for t in msgs} == TYPES
    n30 = SECONDS * 30
    for topic in (*CAM, *TAC, "/franka_gripper/joint_states"):
        assert 0.9 * n30 <= len(msgs[topic]) <= n30 + 1, topic  # 30 Hz less the odd dropped frame
    for topic in (FRANKA, "/franka_state_controller/joint_states"):
        assert 0.95 * SECONDS * 50 <= len(msgs[topic]) <= SECONDS * 50 + 1
    assert len(msgs["/task"]) == 1 and msgs["/task"][0][2].data == "peel the cucumber"
    # log times: non-decreasing overall (the reader merges by time), strictly increasing per topic
    for topic, lst in msgs.items():
        times = np.array([t for t, _, _ in lst])
        assert np.all(np.diff(times) > 0), topic
    # headers are device stamps: a few ms away from the log time, never equal to it everywhere
    for topic in (*CAM, *TAC):
        skew = np.array([t - stamp(m) for t, _, m in msgs[topic]])
        assert np.all(np.abs(skew) < 40_000_000), topic
        assert np.all(skew != 0), topic
    first = [msgs[t][0][0] for t in (*CAM, *TAC, FRANKA)]
    assert max(first) - min(first) < 150_000_000  # streams start within ~100 ms of each other
    assert 1.6e18 < first[0] < 1.8e18


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "folder"])
def test_message_content(logs: dict[str, Path], fmt: str) -> None:
    msgs = read_log(logs[fmt], fmt)
    for topic, (w, h, enc) in {CAM[0]: (160, 120, "rgb8"), CAM[1]: (160, 120, "rgb8"),
                               TAC[0]: (100, 175, "bgr8"), TAC[1]: (100, 175, "bgr8")}.items():
        for _, _, m in msgs[topic][:5]:
            assert (m.width, m.height, m.encoding, m.step) == (w, h, enc, w * 3), topic
            assert image(m).std() > 2.0  # a scene, not a blank frame
    for _, _, m in msgs["/spacenav/twist"]:
        assert not hasattr(m, "header")
        assert all(abs(v) <= 1.0 for v in (m.linear.x, m.linear.y, m.linear.z, m.angular.z))
    twists = [(m.linear.x, m.linear.y, m.linear.z, m.angular.x, m.angular.y, m.angular.z)
              for _, _, m in msgs["/spacenav/twist"]]
    assert all(a != b for a, b in itertools.pairwise(twists))  # published on change only
    joy = msgs["/spacenav/joy"][0][2]
    assert len(joy.axes) == 6 and len(joy.buttons) == 2
    names = [list(m.name) for _, _, m in msgs["/franka_gripper/joint_states"][:1]]
    assert names == [["panda_finger_joint1", "panda_finger_joint2"]]
    arm = msgs["/franka_state_controller/joint_states"][0][2]
    assert list(arm.name) == [f"panda_joint{i}" for i in range(1, 8)]
    o_t_ee = "O_T_EE" if fmt == "rosbag1" else "o_t_ee"
    for _, _, m in msgs[FRANKA][::10]:
        q = np.asarray(m.q)
        np.testing.assert_allclose(np.asarray(getattr(m, o_t_ee)), panda_fk(q).flatten(order="F"), atol=1e-12)
        assert len(m.dq) == 7 and m.robot_mode == 2
        assert len(getattr(m, "tau_J" if fmt == "rosbag1" else "tau_j")) == 7


def test_joy_buttons_drive_the_gripper(logs: dict[str, Path]) -> None:
    msgs = read_log(logs["mcap"], "mcap")
    truth = episode_truth(SynthConfig(seconds=SECONDS, scale=SCALE), 0)
    presses = {b: [t for t, _, m in msgs["/spacenav/joy"] if m.buttons[b] == 1] for b in (0, 1)}
    contact, release = truth.phases[1].start_s, truth.phases[3].start_s
    assert presses[0] and presses[1]
    assert abs((presses[0][0] - truth.start_ns) / 1e9 - contact) < 0.3
    assert abs((presses[1][0] - truth.start_ns) / 1e9 - release) < 0.3
    widths = [2 * m.position[0] for _, _, m in msgs["/franka_gripper/joint_states"]]
    assert max(widths) > 0.075 and min(widths) < 0.045


def test_compressed_cameras(tmp_path: Path) -> None:
    for fmt in ("rosbag1", "mcap"):
        (path,) = write_logs(tmp_path / fmt, SynthConfig(format=fmt, seconds=1.0, scale=SCALE, compressed=True))
        msgs = read_log(path, fmt)
        for cam in CAM:
            assert cam not in msgs
            lst = msgs[cam + "/compressed"]
            assert lst[0][1] == "sensor_msgs/msg/CompressedImage"
            m = lst[0][2]
            assert m.format == "rgb8; jpeg compressed bgr8"
            img = imdecode(bytes(m.data))
            assert img.shape == (120, 160, 3)
        assert msgs[TAC[0]][0][2].encoding == "bgr8"
    (folder,) = write_logs(tmp_path / "folder", SynthConfig(format="folder", seconds=1.0, scale=SCALE,
                                                            compressed=True))
    jpgs = sorted((folder / "wrist").glob("*.jpg"))
    assert len(jpgs) == len(pd.read_csv(folder / "wrist" / "timestamps.csv")) > 25
    assert imread(jpgs[0]).shape == (120, 160, 3)
    assert not list((folder / "tactile_left").glob("*.jpg"))  # tactile stays lossless


def test_folder_format(logs: dict[str, Path]) -> None:
    path = logs["folder"]
    assert json.loads((path / "episode.json").read_text())["task"] == "peel the cucumber"
    for name, (w, h) in {"third_person": (160, 120), "wrist": (160, 120), "tactile_left": (100, 175),
                         "tactile_right": (100, 175)}.items():
        ts = pd.read_csv(path / name / "timestamps.csv")
        assert list(ts.columns) == ["index", "timestamp_ns", "header_ns"]
        files = sorted((path / name).glob("*.png"))
        assert len(files) == len(ts) and 0.9 * SECONDS * 30 <= len(files) <= SECONDS * 30 + 1
        assert np.all(np.diff(ts["timestamp_ns"]) > 0)
        assert imread(files[0]).shape == (h, w, 3)
    rs = pd.read_parquet(path / "robot_state.parquet")
    for col in ["timestamp_ns", *(f"q_{i}" for i in range(1, 8)), *(f"dq_{i}" for i in range(1, 8)),
                "gripper_width", *(f"ee_{r}{c}" for r in range(4) for c in range(4))]:
        assert col in rs.columns, col
    row = rs.iloc[len(rs) // 2]
    ee = row[[f"ee_{r}{c}" for r in range(4) for c in range(4)]].to_numpy(float).reshape(4, 4)
    np.testing.assert_allclose(ee, panda_fk(row[[f"q_{i}" for i in range(1, 8)]].to_numpy(float)), atol=1e-12)
    sm = pd.read_csv(path / "spacemouse.csv")
    assert list(sm.columns) == ["timestamp_ns", "x", "y", "z", "roll", "pitch", "yaw", "button_0", "button_1"]
    assert len(sm) > 10 and set(sm["button_0"]) == {0, 1}


def test_formats_carry_the_same_content(logs: dict[str, Path]) -> None:
    """The same config gives the same messages in every container (the folder's tactile PNGs included)."""
    ref = read_log(logs["rosbag2-sqlite3"], "rosbag2-sqlite3", set(TAC))
    for fmt in ("rosbag1", "rosbag2-mcap", "mcap"):
        other = read_log(logs[fmt], fmt, set(TAC))
        for topic in TAC:
            assert [t for t, _, _ in other[topic]] == [t for t, _, _ in ref[topic]]
            assert all(np.array_equal(image(a[2]), image(b[2])) for a, b in zip(other[topic], ref[topic],
                                                                              strict=True))
    files = sorted((logs["folder"] / "tactile_left").glob("*.png"))
    for i in (0, len(files) // 2):
        assert np.array_equal(imread(files[i]), image(ref[TAC[0]][i][2]))


def test_deterministic(tmp_path: Path) -> None:
    cfg = SynthConfig(format="rosbag2-mcap", seconds=1.0, scale=SCALE, seed=7)
    a = content_hash(read_log(write_logs(tmp_path / "a", cfg)[0], cfg.format))
    b = content_hash(read_log(write_logs(tmp_path / "b", cfg)[0], cfg.format))
    c = content_hash(read_log(write_logs(tmp_path / "c", SynthConfig(format="rosbag2-mcap", seconds=1.0,
                                                                      scale=SCALE, seed=8))[0], cfg.format))
    assert a == b != c
    t1, t2 = episode_truth(cfg, 0), episode_truth(cfg, 0)
    assert np.array_equal(t1.q, t2.q) and t1.phases == t2.phases


def test_episode_truth() -> None:
    cfg = SynthConfig(task="mixed", episodes=len(TASKS), seconds=8.0)
    for ep, task in enumerate(TASKS):
        tr = episode_truth(cfg, ep)
        assert tr.task == task and tr.text
        n = len(tr.t_s)
        assert tr.q.shape == (n, 7) and tr.dq.shape == (n, 7) and tr.ee.shape == (n, 4, 4)
        assert [p.name for p in tr.phases] == ["approach", "contact", "sustained", "release", "retreat"]
        assert tr.phases[0].start_s == 0.0 and tr.phases[-1].end_s == 8.0
        assert all(a.end_s == b.start_s and a.start_s < a.end_s for a, b in itertools.pairwise(tr.phases))
        np.testing.assert_allclose(tr.ee[n // 2], panda_fk(tr.q[n // 2]))
        assert np.abs(np.diff(tr.q, axis=0)).max() < 0.05  # smooth at 50 Hz
        phase = tr.phase_at(tr.t_s)
        assert tr.contact[phase == "approach"].max() < 0.05 and tr.contact[phase == "sustained"].min() > 0.5
        z_contact = tr.ee[phase == "sustained", 2, 3].min()
        assert tr.ee[0, 2, 3] > z_contact + 0.1  # the hand comes down to the object
        if task != "clean-whiteboard":  # the grasping tasks close the gripper on the object
            assert tr.gripper_width[0] > 0.07 and tr.gripper_width[phase == "sustained"].max() < 0.06
    assert episode_truth(SynthConfig(seed=1), 0).q[0, 0] != episode_truth(SynthConfig(seed=2), 0).q[0, 0]


def test_bad_config(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="did you mean 'peel-cucumber'"):
        write_logs(tmp_path / "a", SynthConfig(task="peel-cucumbr"))
    with pytest.raises(ValueError, match="unknown format"):
        write_logs(tmp_path / "a", SynthConfig(format="rosbag3"))
    with pytest.raises(ValueError, match="unknown task"):
        episode_truth(SynthConfig(task="juggle"), 0)
    for bad in (SynthConfig(episodes=0), SynthConfig(seconds=0.1), SynthConfig(scale=0.0),
                SynthConfig(drop_rate=0.9)):
        with pytest.raises(ValueError):
            bad.validate()
    with pytest.raises(ValueError, match="out of range"):
        episode_truth(SynthConfig(episodes=2), 2)
    assert not (tmp_path / "a").exists()
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x.txt").write_text("x")
    with pytest.raises(FileExistsError, match="not an empty folder"):
        write_logs(busy, SynthConfig(seconds=1.0, scale=SCALE))
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError):
        write_logs(tmp_path / "file", SynthConfig(seconds=1.0, scale=SCALE))
    empty = tmp_path / "empty"
    empty.mkdir()
    calls: list[tuple[int, int]] = []
    paths = write_logs(empty, SynthConfig(seconds=1.0, scale=SCALE, episodes=2),
                       progress=lambda d, n: calls.append((d, n)))
    assert [p.name for p in paths] == ["episode_000000.mcap", "episode_000001.mcap"]
    assert calls == [(1, 2), (2, 2)]


def _rho(msgs: Msgs) -> tuple[np.ndarray, np.ndarray]:
    """(log time ns, rho) at each left frame: max of the two sides' deltas, the right's nearest in time."""
    deltas = {}
    for topic in TAC:
        frames = [(t, image(m)) for t, _, m in msgs[topic]]
        deltas[topic] = (np.array([t for t, _ in frames[1:]]),
                         np.array([frame_delta(a, b) for (_, a), (_, b) in itertools.pairwise(frames)]))
    (tl, dl), (tr, dr) = deltas[TAC[0]], deltas[TAC[1]]
    j = np.clip(np.searchsorted(tr, tl), 1, len(tr) - 1)
    j -= (tl - tr[j - 1]) < (tr[j] - tl)
    return tl, np.maximum(dl, dr[j])


@pytest.mark.slow
def test_calibration_peel_cucumber(tmp_path: Path) -> None:
    """Full scale, 3 episodes of 10 s, rho from the written frames read back through rosbags: the paper's
    Peel Cucumber statistics (median 1.73e-3, p90 6.08e-3, gate time average 0.48-0.61) and its phases."""
    cfg = SynthConfig(format="rosbag1", episodes=3, seconds=10.0, task="peel-cucumber", scale=1.0)
    rhos = []
    for ep, path in enumerate(write_logs(tmp_path, cfg)):
        t_ns, rho = _rho(read_log(path, "rosbag1", set(TAC)))
        rhos.append(rho)
        truth = episode_truth(cfg, ep)
        t = (t_ns - truth.start_ns) / 1e9
        phase = truth.phase_at(t)
        g = gate(rho)
        assert 0.45 <= g.mean() <= 0.65, (ep, g.mean())
        approach = g[(phase == "approach") & (t > 0.3)]
        assert 0.15 <= approach.mean() <= 0.4 and approach.std() > 0.02  # low, with small fluctuations
        assert g[phase == "sustained"].mean() > 0.85  # high through sustained contact
        assert np.median(g[phase == "contact"]) > 0.6  # rising at contact
        retreat = g[t > truth.phases[4].start_s + 0.3]
        assert retreat.mean() < 0.4  # low again after release
    pooled = np.concatenate(rhos)
    med, p90 = np.median(pooled), np.percentile(pooled, 90)
    assert 1.3e-3 <= med <= 2.2e-3, med
    assert 4e-3 <= p90 <= 8.5e-3, p90


def test_tactile_cue_decides_the_motion_and_shows_only_in_touch() -> None:
    from tactool.synth.scene import SceneRenderer
    from tactool.synth.tactile import TactileRenderer, frame_size, noise_bank
    from tactool.synth.trajectory import build_script

    plain = SynthConfig(task="play-mahjong", seconds=6.0, scale=0.25, seed=4)
    cued = SynthConfig(task="play-mahjong", seconds=6.0, scale=0.25, seed=4, cue=True)
    assert build_script(plain, 0).cue == 0
    sides = [build_script(cued, ep).cue for ep in range(12)]
    assert set(sides) == {-1, 1} and sides == [build_script(cued, ep).cue for ep in range(12)]
    w, h = frame_size(0.25)
    for ep in range(4):
        s = build_script(cued, ep)
        t0, t1 = s.phases[2].start_s, s.phases[3].start_s  # sustained contact
        dy = panda_fk(s.sample(s.q, t1))[1, 3] - panda_fk(s.sample(s.q, t0))[1, 3]
        assert np.sign(dy) == s.cue and abs(dy) > 0.05  # the tile goes to the cue's side
        rng = np.random.default_rng(0)
        tac = TactileRenderer(s, "left", 0.25, rng, noise_bank(h, w, rng))
        for t in np.arange(0.0, t0 + 0.2, 1 / 30):
            frame = tac.frame(float(t))
        rest = TactileRenderer(s, "left", 0.25, np.random.default_rng(0), noise_bank(h, w, np.random.default_rng(0)))
        diff = np.abs(frame.astype(np.int16) - rest.frame(0.0).astype(np.int16)).sum(axis=(1, 2))
        centre = float((diff * np.arange(h)).sum() / diff.sum())
        assert (centre > h / 2) == (s.cue > 0)  # the ridge presses the lower half for +1, the upper for -1
    # up to sustained contact the cameras see exactly what they see without the cue: only touch tells
    for ep in range(3):
        c, p = build_script(cued, ep), build_script(plain, ep)
        t = c.phases[2].start_s
        rc, rp = SceneRenderer(c, 0.25, np.random.default_rng(1)), SceneRenderer(p, 0.25, np.random.default_rng(1))
        assert np.array_equal(rc.third_person(t), rp.third_person(t)) and np.array_equal(rc.wrist(t), rp.wrist(t))
