"""Synthetic logs of rigs other than the standard one: each option's topics, types, rates and content, read
back through the real readers (rosbags' AnyReader, mcap with mcap_ros2's decoder); the defaults stay the
standard rig's logs."""

from __future__ import annotations

import itertools
import json
from collections import defaultdict
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.messages import ros
from tactool.synth import FORMATS, SynthConfig, episode_truth, rigs, write_logs
from tests.helpers import imdecode

SECONDS = 2.0
SCALE = 0.1
BAGS = ("rosbag1", "rosbag2-sqlite3", "rosbag2-mcap")
CONTAINERS = tuple(f for f in FORMATS if f != "folder")
IMAGE, COMPRESSED = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
JOINT_STATE, STRING = "sensor_msgs/msg/JointState", "std_msgs/msg/String"
FLOAT32_ARRAY, WRENCH = "std_msgs/msg/Float32MultiArray", "geometry_msgs/msg/WrenchStamped"
TAC = {"left": "/xense/left/rectify", "right": "/xense/right/rectify", "thumb": "/xense/thumb/rectify"}
# The standard rig's log at SECONDS, SCALE, seed 0, 1 episode, as written before the other rigs existed.
STANDARD_COUNTS = {
    "/camera_third/color/image_raw": 58, "/camera_wrist/color/image_raw": 58, "/franka_gripper/joint_states": 58,
    "/franka_state_controller/franka_states": 98, "/franka_state_controller/joint_states": 98,
    "/spacenav/joy": 116, "/spacenav/twist": 116, "/task": 1, "/xense/left/rectify": 58, "/xense/right/rectify": 59,
}
STANDARD_TYPES = {
    "/camera_third/color/image_raw": IMAGE, "/camera_wrist/color/image_raw": IMAGE,
    "/xense/left/rectify": IMAGE, "/xense/right/rectify": IMAGE,
    "/franka_state_controller/franka_states": "franka_msgs/msg/FrankaState",
    "/franka_state_controller/joint_states": JOINT_STATE, "/franka_gripper/joint_states": JOINT_STATE,
    "/spacenav/twist": "geometry_msgs/msg/Twist", "/spacenav/joy": "sensor_msgs/msg/Joy", "/task": STRING,
}

Msgs = dict[str, list[tuple[int, Any]]]  # topic -> [(log time ns, decoded message)]


def read(path: Path, fmt: str) -> tuple[dict[str, str], Msgs]:
    """(topic -> type, messages) through rosbags' AnyReader for bags, mcap + mcap_ros2 for MCAP."""
    msgs: Msgs = defaultdict(list)
    types: dict[str, str] = {}
    if fmt in BAGS:
        from rosbags.highlevel import AnyReader

        with AnyReader([path]) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            for con, t, raw in reader.messages():
                msgs[con.topic].append((t, reader.deserialize(raw, con.msgtype)))
    else:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with path.open("rb") as fh:
            mcap = make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = mcap.get_summary()
            assert summary is not None
            types = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
            for _, ch, msg, dec in mcap.iter_decoded_messages():
                msgs[ch.topic].append((msg.log_time, dec))
    return types, msgs


def write(tmp: Path, fmt: str, **opts: Any) -> tuple[SynthConfig, dict[str, str], Msgs]:
    cfg = SynthConfig(format=fmt, seconds=SECONDS, scale=SCALE, **opts)
    (path,) = write_logs(tmp, cfg)
    types, msgs = read(path, fmt)
    return cfg, types, msgs


def rate(lst: list[tuple[int, Any]]) -> float:
    t = np.array([x[0] for x in lst], dtype=np.float64)
    return (len(t) - 1) / ((t[-1] - t[0]) / 1e9)


def assert_rate(lst: list[tuple[int, Any]], hz: float) -> None:
    assert abs(rate(lst) - hz) <= 0.1 * hz, (rate(lst), hz)


def image(msg: Any) -> np.ndarray:
    if hasattr(msg, "format"):
        return imdecode(bytes(msg.data))
    data = np.frombuffer(bytes(msg.data), np.uint8)
    return data.reshape(msg.height, msg.step)[:, : msg.width * 3].reshape(msg.height, msg.width, 3)


def stamp(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def since_start(cfg: SynthConfig, lst: list[tuple[int, Any]]) -> np.ndarray:
    return (np.array([t for t, _ in lst], dtype=np.float64) - episode_truth(cfg, 0).start_ns) / 1e9


def phase_masks(cfg: SynthConfig, lst: list[tuple[int, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(well before contact, in sustained contact) for each message."""
    truth = episode_truth(cfg, 0)
    t = since_start(cfg, lst)
    return t < truth.phases[1].start_s - 0.1, truth.phase_at(t) == "sustained"


# -- the standard rig ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("fmt", ["mcap", "rosbag1"])
def test_defaults_write_the_standard_rig(tmp_path: Path, fmt: str) -> None:
    _, types, msgs = write(tmp_path, fmt)
    assert types == STANDARD_TYPES
    assert {t: len(v) for t, v in msgs.items()} == STANDARD_COUNTS
    assert list(rigs.topic_types(SynthConfig()).items()) == list(ros.topic_types(False).items())
    assert list(rigs.topic_types(SynthConfig(compressed=True)).items()) == list(ros.topic_types(True).items())


def test_standard_streams_keep_their_devices() -> None:
    from tactool.synth.stream import device_streams
    from tactool.synth.trajectory import build_script

    script = build_script(SynthConfig(seconds=1.0, scale=SCALE), 0)
    assert list(device_streams(script, SCALE, False, 0.0)) == [
        "third_person", "wrist", "tactile_left", "tactile_right", "robot", "gripper", "spacemouse"]
    assert rigs.rig_of(SynthConfig()).standard and not rigs.rig_of(SynthConfig(tactile_hz=25)).standard


# -- cameras ------------------------------------------------------------------------------------------------

def test_four_cameras_at_10_hz(tmp_path: Path) -> None:
    _, types, msgs = write(tmp_path, "rosbag2-sqlite3", cameras=4, camera_hz=10.0)
    cams = ["/camera_third/color/image_raw", "/camera_wrist/color/image_raw", "/camera_side/color/image_raw",
            "/camera_top/color/image_raw"]
    assert {t: types[t] for t in cams} == dict.fromkeys(cams, IMAGE)
    assert set(types) == set(STANDARD_TYPES) | set(cams)
    for topic in cams:
        assert_rate(msgs[topic], 10.0)
        assert image(msgs[topic][0][1]).shape == (48, 64, 3)
    frames = {topic: image(msgs[topic][len(msgs[topic]) // 2][1]).astype(np.int16) for topic in cams}
    for a, b in itertools.combinations(cams, 2):
        assert np.abs(frames[a] - frames[b]).mean() > 5.0, (a, b)  # each camera sees its own view
    frame_ids = {msgs[t][0][1].header.frame_id for t in cams}
    assert frame_ids == {"camera_third_color_optical_frame", "camera_wrist_color_optical_frame",
                         "camera_side_color_optical_frame", "camera_top_color_optical_frame"}
    assert_rate(msgs["/xense/left/rectify"], 30.0)  # the other devices keep their rates


def test_one_camera(tmp_path: Path) -> None:
    _, types, msgs = write(tmp_path, "mcap", cameras=1, compressed=True)
    assert [t for t in types if "camera" in t] == ["/camera_third/color/image_raw/compressed"]
    assert types["/camera_third/color/image_raw/compressed"] == COMPRESSED
    assert_rate(msgs["/camera_third/color/image_raw/compressed"], 30.0)


# -- tactile ------------------------------------------------------------------------------------------------

def test_three_tactile_sensors_at_60_hz_distinct(tmp_path: Path) -> None:
    cfg, types, msgs = write(tmp_path, "rosbag1", tactile=3, tactile_hz=60.0)
    assert {t: types[t] for t in TAC.values()} == dict.fromkeys(TAC.values(), IMAGE)
    for name, topic in TAC.items():
        assert_rate(msgs[topic], 60.0)
        assert msgs[topic][0][1].header.frame_id == f"xense_{name}"
    # each its own gel (shading, markers) and its own imprint: no two alike, at rest or in contact
    _, sustained = phase_masks(cfg, msgs[TAC["thumb"]])
    mid = int(np.flatnonzero(sustained)[len(np.flatnonzero(sustained)) // 2])
    for i in (0, mid):
        frames = [image(msgs[topic][i][1]).astype(np.int16) for topic in TAC.values()]
        for a, b in itertools.combinations(frames, 2):
            assert np.abs(a - b).mean() > 1.0
    thumb = [image(m).astype(np.int16) for _, m in msgs[TAC["thumb"]]]
    assert np.abs(thumb[mid] - thumb[0]).mean() > 2 * np.abs(thumb[2] - thumb[0]).mean()  # it touches too


def test_tactile_at_25_hz(tmp_path: Path) -> None:
    _, types, msgs = write(tmp_path, "mcap", tactile_hz=25.0)
    assert set(types) == set(STANDARD_TYPES)
    for topic in (TAC["left"], TAC["right"]):
        assert_rate(msgs[topic], 25.0)
        skew = np.array([t - stamp(m) for t, m in msgs[topic]])
        assert np.all(np.abs(skew) < 40_000_000)  # stamped at their own capture times
    assert_rate(msgs["/camera_third/color/image_raw"], 30.0)


def test_one_tactile_sensor(tmp_path: Path) -> None:
    _, types, _ = write(tmp_path, "rosbag2-mcap", tactile=1)
    assert [t for t in types if "xense" in t] == [TAC["left"]]


def test_taxel_skins(tmp_path: Path) -> None:
    cfg, types, msgs = write(tmp_path, "rosbag2-mcap", tactile=3, tactile_type="taxel", tactile_hz=100.0)
    skins = [f"/anyskin/{n}/data" for n in ("left", "right", "thumb")]
    assert not any("xense" in t for t in types)
    assert {t: types[t] for t in skins} == dict.fromkeys(skins, FLOAT32_ARRAY)
    arrays = {}
    for topic in skins:
        assert_rate(msgs[topic], 100.0)
        m = msgs[topic][0][1]
        assert [d.size for d in m.layout.dim] == [4, 4, 3]
        arrays[topic] = np.stack([np.asarray(x.data, np.float32).reshape(4, 4, 3) for _, x in msgs[topic]])
        before, sustained = phase_masks(cfg, msgs[topic])
        a = arrays[topic]
        assert np.abs(a[before]).mean() < 0.01  # ~0 with small noise out of contact
        assert np.abs(a[sustained][..., 2]).mean() > 10 * np.abs(a[before][..., 2]).mean()  # pressed
        slip = np.abs(np.diff(a[..., :2], axis=0))
        assert slip[sustained[1:]].mean() > slip[before[1:]].mean()  # x / y follow the stroke
    for one, other in itertools.combinations(skins, 2):
        assert not np.allclose(arrays[one][:50], arrays[other][:50])


# -- force/torque -------------------------------------------------------------------------------------------

def test_wrench_at_500_hz(tmp_path: Path) -> None:
    cfg, types, msgs = write(tmp_path, "mcap", ft_hz=500.0, task="clean-whiteboard")
    assert types["/ft_sensor/wrench"] == WRENCH and set(types) == set(STANDARD_TYPES) | {"/ft_sensor/wrench"}
    lst = msgs["/ft_sensor/wrench"]
    assert_rate(lst, 500.0)
    assert lst[0][1].header.frame_id == "ft_sensor"
    w = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x, m.wrench.torque.y,
                   m.wrench.torque.z] for _, m in lst])
    before, sustained = phase_masks(cfg, lst)
    assert np.abs(w[before, :3]).max() < 0.5  # noise only before contact
    assert w[sustained, 2].mean() < -8.0  # pressing along the tool
    shear = np.hypot(w[sustained, 0], w[sustained, 1])
    assert shear.max() > 2.0 and shear.max() > 5 * np.hypot(w[before, 0], w[before, 1]).max()  # wiping drags


# -- robots -------------------------------------------------------------------------------------------------

ARM6_TOPICS = {"/joint_states": JOINT_STATE, "/joint_target": JOINT_STATE, "/gripper/joint_states": JOINT_STATE,
               "/camera_wrist/color/image_raw/compressed": COMPRESSED, "/xense/left/rectify": IMAGE,
               "/xense/right/rectify": IMAGE, "/task": STRING}


def test_arm6(tmp_path: Path) -> None:
    cfg, types, msgs = write(tmp_path, "rosbag1", robot="arm6")
    assert types == ARM6_TOPICS
    joints = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
              "wrist_3_joint"]
    for topic in ("/joint_states", "/joint_target"):
        assert_rate(msgs[topic], 50.0)
        assert all(list(m.name) == joints for _, m in msgs[topic])
    state = msgs["/joint_states"][len(msgs["/joint_states"]) // 2][1]
    assert len(state.position) == len(state.velocity) == len(state.effort) == 6
    assert np.abs(np.asarray(state.effort)).max() > 1.0
    q = np.array([m.position for _, m in msgs["/joint_states"]])
    assert np.abs(np.diff(q, axis=0)).max() < 0.15 and np.ptp(q, axis=0)[1:4].min() > 0.1  # smooth, moving
    # the command leads the measured joints
    tq = np.array([m.position for _, m in msgs["/joint_target"]])
    ts, tt = since_start(cfg, msgs["/joint_states"]), since_start(cfg, msgs["/joint_target"])
    err = {lag: np.abs(np.interp(tt, ts + lag, q[:, 2]) - tq[:, 2])[20:-20].mean() for lag in (0.0, -0.03)}
    assert err[-0.03] < err[0.0]
    grip = msgs["/gripper/joint_states"]
    assert all(list(m.name) == ["gripper_finger_joint"] for _, m in grip)
    widths = [m.position[0] for _, m in grip]
    assert max(widths) > 0.075 and min(widths) < 0.045
    cam = msgs["/camera_wrist/color/image_raw/compressed"]
    assert_rate(cam, 10.0)
    assert image(cam[0][1]).shape == (48, 64, 3)


def test_arm6_explicit_cameras_apply() -> None:
    rig = rigs.rig_of(SynthConfig(robot="arm6", cameras=3, camera_hz=15.0))
    assert [c.name for c in rig.cameras] == ["wrist", "third_person", "side"]
    assert rig.camera_hz == 15.0 and rig.compressed
    assert "/camera_side/color/image_raw/compressed" in rigs.topic_types(rig)


def test_bimanual(tmp_path: Path) -> None:
    cfg, types, msgs = write(tmp_path, "rosbag2-sqlite3", robot="bimanual")
    assert types == {
        "/camera_third/color/image_raw": IMAGE, "/left_wrist/color/image_raw": IMAGE,
        "/right_wrist/color/image_raw": IMAGE, "/xense/left/rectify": IMAGE, "/xense/right/rectify": IMAGE,
        "/left_arm/joint_states": JOINT_STATE, "/right_arm/joint_states": JOINT_STATE,
        "/left_arm/joint_target": JOINT_STATE, "/right_arm/joint_target": JOINT_STATE, "/task": STRING}
    for side in ("left", "right"):
        names = [*(f"{side}_panda_joint{i}" for i in range(1, 8)), f"{side}_panda_finger_joint1",
                 f"{side}_panda_finger_joint2"]
        for topic in (f"/{side}_arm/joint_states", f"/{side}_arm/joint_target"):
            assert_rate(msgs[topic], 50.0)
            assert list(msgs[topic][0][1].name) == names
    left = np.array([m.position for _, m in msgs["/left_arm/joint_states"]])
    right = np.array([m.position for _, m in msgs["/right_arm/joint_states"]])
    truth = episode_truth(cfg, 0)
    t = (np.array([stamp(m) for _, m in msgs["/left_arm/joint_states"]]) - truth.start_ns) / 1e9  # capture times
    np.testing.assert_allclose(left[:, :7], np.stack([np.interp(t, truth.t_s, truth.q[:, i]) for i in range(7)], -1),
                               atol=2e-3)  # the left arm does the task
    np.testing.assert_allclose(2 * left[:, 7], np.interp(t, truth.t_s, truth.gripper_width), atol=2e-3)
    assert np.ptp(right[:, :7], axis=0).max() > 0.05 and not np.allclose(left[:20, :7], right[:20, :7], atol=0.05)
    mid = len(msgs["/left_wrist/color/image_raw"]) // 2
    views = [image(msgs[t][mid][1]).astype(np.int16) for t in
             ("/camera_third/color/image_raw", "/left_wrist/color/image_raw", "/right_wrist/color/image_raw")]
    for a, b in itertools.combinations(views, 2):
        assert np.abs(a - b).mean() > 5.0


# -- every container, every option --------------------------------------------------------------------------

EVERYTHING: dict[str, Any] = {"robot": "bimanual", "cameras": 4, "camera_hz": 15.0, "tactile": 3,
                              "tactile_type": "taxel", "tactile_hz": 50.0, "ft_hz": 200.0}


@pytest.mark.parametrize("fmt", CONTAINERS)
def test_every_option_in_every_container(tmp_path: Path, fmt: str) -> None:
    cfg = SynthConfig(format=fmt, seconds=1.0, scale=SCALE, **EVERYTHING)
    (path,) = write_logs(tmp_path, cfg)
    types, msgs = read(path, fmt)
    assert types == rigs.topic_types(cfg)
    assert set(msgs) == set(types)
    assert "/camera_side/color/image_raw" in types  # bimanual's fourth camera
    wrench = msgs["/ft_sensor/wrench"]
    assert abs(len(wrench) - 200) <= 10 and wrench[0][1].header.frame_id == "ft_sensor"
    skin = msgs["/anyskin/thumb/data"][0][1]
    assert np.asarray(skin.data, np.float32).shape == (48,)


def test_rig_options_are_checked() -> None:
    for field, bad in [("cameras", 0), ("cameras", 5), ("camera_hz", 0.5), ("camera_hz", 121.0), ("tactile", 4),
                       ("tactile", 0), ("tactile_hz", 4.0), ("tactile_hz", 300.0), ("tactile_type", "gel"),
                       ("ft_hz", 0.0), ("ft_hz", 5000.0), ("robot", "ur5")]:
        with pytest.raises(ValueError, match=field):
            SynthConfig(**cast(dict[str, Any], {field: bad})).validate()
    with pytest.raises(ValueError, match="did you mean 'arm6'"):
        SynthConfig(robot="arm7").validate()  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"folder.*robot='arm6'"):
        SynthConfig(format="folder", robot="arm6").validate()
    with pytest.raises(ValueError, match=r"folder.*ft_hz=500"):
        SynthConfig(format="folder", ft_hz=500.0).validate()
    SynthConfig(format="folder", compressed=True, cue=True).validate()  # the standard rig's options still go


def test_cli(tmp_path: Path) -> None:
    from tactool.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["synth", str(tmp_path / "logs"), "-n", "1", "-s", "1", "--scale", "0.1", "--robot",
                              "arm6", "--tactile", "1", "--tactile-type", "taxel", "--tactile-hz", "60",
                              "--ft-hz", "100", "--cameras", "3", "--camera-hz", "12", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["config"]["robot"] == "arm6"
    assert {k: out["config"][k] for k in ("cameras", "camera_hz", "tactile", "tactile_hz", "tactile_type", "ft_hz")} \
        == {"cameras": 3, "camera_hz": 12.0, "tactile": 1, "tactile_hz": 60.0, "tactile_type": "taxel", "ft_hz": 100.0}
    types, _ = read(Path(out["logs"][0]), "mcap")
    assert "/anyskin/left/data" in types and "/ft_sensor/wrench" in types
    assert [t for t in types if "camera" in t] == [f"/camera_{n}/color/image_raw/compressed" for n in ("wrist", "third",
                                                                                                    "side")]
    assert "/franka_state_controller/franka_states" not in types
    bad = runner.invoke(app, ["synth", str(tmp_path / "f"), "--format", "folder", "--ft-hz", "100", "-n", "1"])
    assert bad.exit_code != 0 and "folder" in bad.output
    helptext = runner.invoke(app, ["synth", "--help"], terminal_width=200).output
    for opt in ("--cameras", "--camera-hz", "--tactile", "--tactile-hz", "--tactile-type", "--ft-hz", "--robot"):
        assert opt in helptext
