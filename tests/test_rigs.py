"""Other labs' rigs, converted faithfully: any number of cameras and tactile sensors, tactile sensors slower
or faster than the grid, other grid rates and robot types. The logs are written by hand with rosbags
(tests/rigbag.py) and every value is checked against an independent computation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.dataset.reader import read_columns
from tests import rawlog, rigbag
from tests.helpers import imread

pytestmark = pytest.mark.slow  # each converts a log end to end (10-30 s on 2 cores)
runner = CliRunner()
PANDA = [f"panda_joint{i}" for i in range(1, 8)]
DELTA, RHO, GATE = "observation.contact.delta", "observation.contact.rho", "observation.contact.gate"


def convert(logs: list[Path], out: Path, *extra: str) -> dict[str, object]:
    r = runner.invoke(app, ["convert", *map(str, logs), "--out", str(out), "--tactile-storage", "image", "--quiet",
                            "--json", *extra])
    assert r.exit_code == 0, r.output
    return dict(json.loads(r.stdout))


def info(root: Path) -> dict[str, object]:
    return dict(json.loads((root / "meta" / "info.json").read_text()))


def episode_meta(root: Path, e: int = 0) -> dict[str, Any]:
    return dict(json.loads((root / "meta" / "tactool" / "episodes" / f"episode_{e:06d}.json").read_text()))


def grid_of(root: Path, fps: int, e: int = 0) -> np.ndarray:
    meta = episode_meta(root, e)
    n = int(meta["length"])
    return int(meta["grid_start_ns"]) + (np.arange(n, dtype=np.int64) * 1_000_000_000) // fps


def expected_rho(frames: dict[str, list[np.ndarray]], times: dict[str, np.ndarray], grid: np.ndarray) -> np.ndarray:
    """rho over the views from the frames nearest each grid time, the repeat rule by message index."""
    per_view = []
    for name, fr in frames.items():
        idx = rawlog.nearest_index(times[name], grid)
        chosen = [fr[i] for i in idx]
        per_view.append(rawlog.reference_rho(chosen, chosen, idx, idx))
    return np.max(np.stack(per_view), axis=0)


def test_three_cameras_and_gelsight_at_25_hz(tmp_path: Path) -> None:
    """Three cameras, two GelSight-style sensors at 25 Hz on the 30 Hz grid: every camera is kept under its
    name, delta has one entry per sensor, and a step that repeats a 25 Hz frame holds the last delta instead
    of reading 0 in the middle of the contact."""
    secs = 3.0
    gels = {"left": rigbag.gel_frames(secs, 25.0, seed=1), "right": rigbag.gel_frames(secs, 25.0, seed=2)}
    streams = [rigbag.camera("/cam_front/color/image_raw", 30, secs, 3),
               rigbag.camera("/cam_wrist/image_raw", 30, secs, 4), rigbag.camera("/cam_side/image_raw", 30, secs, 5),
               rigbag.joints("/joint_states", PANDA)]
    streams += [rigbag.frames(f"/gelsight_{side}/image_raw", 25.0, fr) for side, fr in gels.items()]
    log = rigbag.write_bag(tmp_path / "three_cams", streams, secs)
    out = tmp_path / "ds"
    convert([log], out)
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    assert [k for k in feats if k.startswith("observation.images.")] == [
        "observation.images.third_person", "observation.images.wrist", "observation.images.side"]
    assert [k for k in feats if k.startswith("observation.tactile.")] == [
        "observation.tactile.left", "observation.tactile.right"]
    assert feats[DELTA]["shape"] == [2] and feats[DELTA]["names"] == ["left", "right"]
    assert info(out)["robot_type"] == "franka"  # Panda joint names
    grid = grid_of(out, 30)
    times = {s: rigbag.times(25.0, secs) for s in gels}
    want = expected_rho(gels, times, grid)
    cols = read_columns(out, [RHO, DELTA])
    rho = cols[RHO].reshape(-1).astype(np.float64)
    np.testing.assert_allclose(rho, want, atol=1e-6)
    idx = rawlog.nearest_index(times["left"], grid)
    repeats = np.flatnonzero(np.r_[False, idx[1:] == idx[:-1]])
    assert len(repeats) >= len(grid) // 8  # one step in six repeats a 25 Hz frame
    assert np.all(rho[repeats] > 0) and np.all(rho[1:] > 0)  # noise and the press: never a 0 inside
    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    assert man["gate"]["repeats"]["rule"] == "hold"
    streams_meta = episode_meta(out)["streams"]
    assert isinstance(streams_meta, dict) and set(streams_meta) == {"third_person", "wrist", "side", "tactile_left",
                                                                    "tactile_right"}


def test_one_tactile_sensor_fps_15_and_robot_type(tmp_path: Path) -> None:
    secs = 2.0
    gel = rigbag.gel_frames(secs, 60.0, seed=7)  # a 60 Hz sensor: the 15 Hz grid takes every fourth frame
    log = rigbag.write_bag(tmp_path / "one", [rigbag.camera("/camera/color/image_raw", 30, secs, 1),
                                              rigbag.frames("/digit/image_raw", 60.0, gel),
                                              rigbag.joints("/joint_states", PANDA)], secs)
    out = tmp_path / "ds"
    convert([log], out, "--fps", "15", "--robot-type", "panda_lab3")
    inf = info(out)
    assert inf["fps"] == 15 and inf["robot_type"] == "panda_lab3"
    feats = inf["features"]
    assert isinstance(feats, dict) and feats[DELTA]["shape"] == [1] and feats[DELTA]["names"] == ["digit"]
    grid = grid_of(out, 15)
    assert abs(len(grid) - secs * 15) <= 1
    cols = read_columns(out, [RHO, DELTA, "timestamp"])
    np.testing.assert_allclose(cols["timestamp"], np.arange(len(grid)) / 15, atol=1e-6)
    want = expected_rho({"digit": gel}, {"digit": rigbag.times(60.0, secs)},
                        grid)
    np.testing.assert_allclose(cols[RHO].reshape(-1), want, atol=1e-6)
    np.testing.assert_allclose(cols[DELTA].reshape(-1), want, atol=1e-6)  # one sensor: rho is its delta
    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    assert man["sync"]["fps"] == 15


def test_four_cameras_three_tactile(tmp_path: Path) -> None:
    secs = 1.5
    cams = ["/camera_third/color/image_raw", "/camera_wrist/color/image_raw", "/camera_side/color/image_raw",
            "/camera_top/color/image_raw"]
    gels = {n: rigbag.gel_frames(secs, 30.0, seed=10 + i) for i, n in enumerate(("left", "right", "thumb"))}
    streams = [rigbag.camera(c, 30, secs, i) for i, c in enumerate(cams)] + [rigbag.joints("/joint_states", PANDA)]
    streams += [rigbag.frames(f"/xense/{n}/rectify", 30.0, fr) for n, fr in gels.items()]
    out = tmp_path / "ds"
    convert([rigbag.write_bag(tmp_path / "four", streams, secs)], out)
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    assert [k.split(".")[-1] for k in feats if k.startswith("observation.images.")] == ["third_person", "wrist", "side",
                                                                                       "top"]
    assert feats[DELTA]["names"] == ["left", "right", "thumb"]
    grid = grid_of(out, 30)
    times = {n: rigbag.times(30.0, secs) for n in gels}
    cols = read_columns(out, [RHO, DELTA])
    np.testing.assert_allclose(cols[RHO].reshape(-1), expected_rho(gels, times, grid), atol=1e-6)
    np.testing.assert_allclose(cols[RHO].reshape(-1), cols[DELTA].max(axis=1), atol=1e-7)
    r = runner.invoke(app, ["validate", str(out), "--json"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["curate", "filter", str(out), "--out", str(tmp_path / "f"), "--require", "top",
                            "--require", "tactile_thumb", "--json"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["curate", "filter", str(out), "--out", str(tmp_path / "g"), "--require", "tpo"])
    assert r.exit_code == 1 and "did you mean top" in str(r.exception)


def test_gelsight_mini_recordings_at_25_hz(refdata: Path, tmp_path: Path) -> None:
    """The real GelSight Mini recording (press, slide, release) published at its 25 Hz into a log on the
    30 Hz grid: no grid step inside the recording reads rho = 0, and rho is the independent computation."""
    files = sorted((refdata / "tactile_gsrobotics" / "decoded_png" / "mini_example").glob("frame_*.png"))
    frames = [imread(f)[..., ::-1].copy() for f in files]  # BGR files -> RGB
    secs = len(frames) / 25.0
    log = rigbag.write_bag(tmp_path / "mini", [
        rigbag.frames("/gelsight_mini/image_raw", 25.0, frames),
        rigbag.camera("/camera/color/image_raw", 30, secs, 1), rigbag.joints("/joint_states", PANDA)], secs)
    out = tmp_path / "ds"
    convert([log], out)
    grid = grid_of(out, 30)
    times = rigbag.times(25.0, secs)
    cols = read_columns(out, [RHO])
    rho = cols[RHO].reshape(-1).astype(np.float64)
    np.testing.assert_allclose(rho, expected_rho({"mini": frames}, {"mini": times}, grid), atol=1e-6)
    idx = rawlog.nearest_index(times, grid)
    repeated = np.flatnonzero(np.r_[False, idx[1:] == idx[:-1]])
    assert len(repeated) > 20 and np.all(rho[repeated] > 0)
    assert np.count_nonzero(rho[1:] == 0) == 0



def test_joint_states_of_another_robot_with_and_without_its_urdf(tmp_path: Path) -> None:
    """A 6-axis arm's joint states only: never Panda kinematics. Without a URDF the state is the joints and
    the gripper, the action the next joints (--action auto), and ee-next is refused; with the URDF the
    end-effector pose is its forward kinematics."""
    from scipy.spatial.transform import Rotation

    from tests.test_robot_model import UR_JOINTS, ur5e_fk, ur5e_urdf

    secs = 2.0
    log = rigbag.write_bag(tmp_path / "ur", [rigbag.camera("/camera/color/image_raw", 30, secs, 1),
                                             rigbag.joints("/joint_states", list(UR_JOINTS))], secs)
    out = tmp_path / "ds"
    convert([log], out)
    inf = info(out)
    feats = inf["features"]
    assert isinstance(feats, dict) and inf["robot_type"] == "unknown"
    assert feats["observation.state"]["names"] == [*(f"joint_{i}" for i in range(1, 7)), "gripper_width"]
    assert feats["action"]["names"] == [*(f"joint_{i}" for i in range(1, 7)), "gripper_width_next"]
    notes = episode_meta(out)["notes"]
    assert isinstance(notes, list) and any("no end-effector pose" in n and "--urdf" in n for n in notes)
    grid = grid_of(out, 30)
    t = (grid - rigbag.T0) / 1e9
    cols = read_columns(out, ["observation.state", "action"])
    q_true = rigbag.q_of(t, 6)
    np.testing.assert_allclose(cols["observation.state"][:, :6], q_true, atol=2e-4)  # interpolated at 50 Hz

    r = runner.invoke(app, ["convert", str(log), "--out", str(tmp_path / "ee"), "--action", "ee-next", "--quiet"])
    assert r.exit_code == 1 and "needs the end-effector pose" in r.output.replace("\n", " ")
    assert not (tmp_path / "ee").exists()

    urdf = ur5e_urdf(tmp_path / "ur5e.urdf")
    out2 = tmp_path / "ds_urdf"
    convert([log], out2, "--urdf", str(urdf), "--robot-type", "ur5e")
    feats2 = info(out2)["features"]
    assert isinstance(feats2, dict) and info(out2)["robot_type"] == "ur5e"
    assert feats2["observation.state"]["names"][-6:] == ["ee_x", "ee_y", "ee_z", "ee_rx", "ee_ry", "ee_rz"]
    assert feats2["action"]["names"][:3] == ["ee_x", "ee_y", "ee_z"]  # auto: the pose is known now
    st = read_columns(out2, ["observation.state"])["observation.state"].astype(np.float64)
    want = np.stack([ur5e_fk(q) for q in st[:, :6]])  # FK of the stored (interpolated) joints
    np.testing.assert_allclose(st[:, 7:10], want[:, :3, 3], atol=1e-4)
    angle = (Rotation.from_rotvec(st[:, 10:13]).inv() * Rotation.from_matrix(want[:, :3, :3])).magnitude()
    assert angle.max() < 1e-3
    r = runner.invoke(app, ["convert", str(log), "--out", str(tmp_path / "bad"), "--urdf",
                            str(tmp_path / "missing.urdf")])
    assert r.exit_code != 0 and "missing.urdf" in str(r.exception) + r.output


def test_wrench_topic_effort_and_what_is_left_out(tmp_path: Path) -> None:
    """A 1 kHz force/torque topic is averaged over each grid step (every sample counts); joint torques are
    kept with --extras effort; the topics the dataset does not take are listed with the reason, by
    `tactool inspect` before conversion and in the episode metadata after it."""
    secs = 2.0

    def wrench(i: int, t: float) -> np.ndarray:
        return np.array([np.sin(20 * t), 2.0, -t, 0.1 * i % 7, 0.0, np.cos(5 * t)])

    streams = [rigbag.camera("/camera/color/image_raw", 30, secs, 1), rigbag.joints("/joint_states", PANDA,
                                                                                    effort=True),
               rigbag.Stream("/ft_sensor/wrench", "wrench", 1000.0, wrench),
               rigbag.camera("/camera/depth/image_rect_raw", 30, secs, 2),
               rigbag.Stream("/turtle1/cmd_vel", "twist", 10.0, lambda i, t: np.zeros(6))]
    log = rigbag.write_bag(tmp_path / "ft", streams, secs)
    r = runner.invoke(app, ["inspect", str(log), "--json"])
    assert r.exit_code == 0, r.output
    before = {x["topic"]: x["why"] for x in json.loads(r.stdout)["left_out"]}
    assert set(before) == {"/camera/depth/image_rect_raw", "/turtle1/cmd_vel"}
    assert "depth" in before["/camera/depth/image_rect_raw"]
    out = tmp_path / "ds"
    convert([log], out, "--extras", "effort")
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    assert feats["observation.wrench"]["names"] == ["fx", "fy", "fz", "tx", "ty", "tz"]
    assert feats["observation.effort"]["shape"] == [7]
    grid = grid_of(out, 30)
    cols = read_columns(out, ["observation.wrench", "observation.effort"])
    wt = rigbag.times(1000.0, secs)
    wv = np.stack([wrench(i, (t - rigbag.T0) / 1e9) for i, t in enumerate(wt.tolist())])
    period = 1_000_000_000 // 30
    want = np.stack([wv[(wt > g - period) & (wt <= g)].mean(axis=0) for g in grid])
    np.testing.assert_allclose(cols["observation.wrench"], want, rtol=1e-5, atol=1e-5)
    t = (grid - rigbag.T0) / 1e9
    np.testing.assert_allclose(cols["observation.effort"], 0.5 * np.cos(t[:, None] + np.arange(7)), atol=3e-4)
    after = {x["topic"]: x["why"] for x in episode_meta(out)["left_out"]}
    assert after == before
    r = runner.invoke(app, ["convert", str(log), "--out", str(tmp_path / "x"), "--extras", "torque"])
    assert r.exit_code == 2 and "--extras 'torque'" in r.output


def test_franka_state_wrench_and_torques_are_listed_or_kept(tmp_path: Path) -> None:
    """The standard rig's FrankaState carries the external wrench estimate and the joint torques: listed as
    left out by default (the standard rig's features stay as they are), kept with --extras wrench,effort."""
    from tactool.synth import SynthConfig, write_logs

    logs = write_logs(tmp_path / "logs", SynthConfig(seconds=1.0, scale=0.1, format="rosbag1"))
    out = tmp_path / "std"
    convert(logs, out)
    feats = info(out)["features"]
    assert isinstance(feats, dict) and "observation.wrench" not in feats and "observation.effort" not in feats
    fields = {x.get("field") for x in episode_meta(out)["left_out"]}
    assert {"external wrench estimate", "joint torques"} <= fields
    out2 = tmp_path / "extras"
    convert(logs, out2, "--extras", "wrench,effort")
    feats2 = info(out2)["features"]
    assert isinstance(feats2, dict) and feats2["observation.wrench"]["shape"] == [6]
    cols = read_columns(out2, ["observation.wrench", "observation.effort"])
    assert np.all(np.isfinite(cols["observation.wrench"])) and np.abs(cols["observation.effort"]).max() > 0
    fields2 = {x.get("field") for x in episode_meta(out2).get("left_out", [])}
    assert not fields2 & {"external wrench estimate", "joint torques"}


def _joint_topic(log: Path, topic: str) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(header times, names, positions) of a JointState topic, read with rosbags alone."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    times: list[int] = []
    pos: list[np.ndarray] = []
    names: list[str] = []
    with AnyReader([log], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for conn, _, raw in r.messages([c for c in r.connections if c.topic == topic]):
            m: Any = r.deserialize(raw, conn.msgtype)
            times.append(int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec))
            names = list(m.name)
            pos.append(np.asarray(m.position, dtype=np.float64))
    return np.asarray(times, dtype=np.int64), names, np.stack(pos)


def test_six_axis_arm_with_a_joint_target_topic(tmp_path: Path) -> None:
    """A 6-axis arm (JointState at 50 Hz, a 10 Hz compressed wrist camera, a JointState target topic):
    `--suggest-mapping` writes a mapping that converts as written, the state has its 6 joints, and
    `--action target` takes the target topic's positions on the grid."""
    from tactool.synth import SynthConfig, write_logs

    log = write_logs(tmp_path / "logs", SynthConfig(robot="arm6", seconds=2.0, scale=0.2,
                                                    format="rosbag2-sqlite3"))[0]
    rig = tmp_path / "rig.yaml"
    r = runner.invoke(app, ["inspect", str(log), "--suggest-mapping", str(rig), "--json"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "ds"
    convert([log], out, "--mapping", str(rig), "--action", "target")
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    assert feats["observation.state"]["names"] == [*(f"joint_{i}" for i in range(1, 7)), "gripper_width"]
    assert feats["action"]["names"] == [*(f"joint_{i}_target" for i in range(1, 7)), "gripper_width_next"]
    assert [k for k in feats if k.startswith("observation.images.")] == ["observation.images.wrist"]
    grid = grid_of(out, 30)
    tt, names, tq = _joint_topic(log, "/joint_target")
    assert len(names) == 6
    want = np.stack([np.interp(grid, tt, tq[:, j]) for j in range(6)], axis=1)
    act = read_columns(out, ["action"])["action"].astype(np.float64)
    np.testing.assert_allclose(act[:, :6], want, atol=1e-5)
    r = runner.invoke(app, ["convert", str(log), "--out", str(tmp_path / "x"), "--action", "ee-next"])
    assert r.exit_code == 1 and "--urdf" in r.output.replace("\n", " ")


def test_bimanual_pair(tmp_path: Path) -> None:
    """Two 7-axis arms with wrist cameras and target topics: detected as arms left and right, state and
    action concatenated with the arm's name in front, each arm's end-effector from Panda kinematics."""
    from tactool.core.kinematics import panda_fk
    from tactool.synth import SynthConfig, write_logs

    log = write_logs(tmp_path / "logs", SynthConfig(robot="bimanual", seconds=2.0, scale=0.2,
                                                    format="rosbag2-sqlite3"))[0]
    out = tmp_path / "ds"
    convert([log], out)
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    names = feats["observation.state"]["names"]
    assert names[:8] == [*(f"left_joint_{i}" for i in range(1, 8)), "left_gripper_width"]
    assert names[14:22] == [*(f"right_joint_{i}" for i in range(1, 8)), "right_gripper_width"]
    assert {"observation.images.left_wrist", "observation.images.right_wrist"} <= set(feats)
    mapping = episode_meta(out)["mapping"]
    assert set(mapping["arms"]) == {"left", "right"}
    grid = grid_of(out, 30)
    st = read_columns(out, ["observation.state"])["observation.state"].astype(np.float64)
    for side, at in (("left", 0), ("right", 14)):
        t, jn, q = _joint_topic(log, f"/{side}_arm/joint_states")
        arm = [i for i, n in enumerate(jn) if "finger" not in n]
        fingers = [i for i, n in enumerate(jn) if "finger" in n]
        q_grid = np.stack([np.interp(grid, t, q[:, j]) for j in arm], axis=1)
        np.testing.assert_allclose(st[:, at:at + 7], q_grid, atol=1e-5)
        width = np.interp(grid, t, q[:, fingers].sum(axis=1))
        np.testing.assert_allclose(st[:, at + 7], width, atol=1e-5)
        ee = np.stack([panda_fk(x)[:3, 3] for x in st[:, at:at + 7]])
        np.testing.assert_allclose(st[:, at + 8:at + 11], ee, atol=2e-3)  # FK of interpolated joints
    rig = tmp_path / "rig.yaml"
    r = runner.invoke(app, ["inspect", str(log), "--suggest-mapping", str(rig)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["convert", str(log), "--out", str(tmp_path / "t"), "--action", "target", "--mapping",
                            str(rig), "--quiet"])  # the suggested mapping converts as written
    assert r.exit_code == 0, r.output
    act = info(tmp_path / "t")["features"]["action"]  # type: ignore[index]
    assert act["shape"] == [16] and act["names"][7] == "left_gripper_width_next"


def test_taxel_skin_as_float_tactile_views(tmp_path: Path) -> None:
    """Magnetometer skins published as Float32MultiArray (4, 4, 3): float features observation.tactile.<name>
    (flat, 48 values), the gate on them with the same formula in the sensor's units (delta = mean |x_t -
    x_{t-1}|), and `tactool gate` recomputes the same values from the stored columns."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from tactool.synth import SynthConfig, write_logs

    log = write_logs(tmp_path / "logs", SynthConfig(tactile_type="taxel", seconds=2.0, scale=0.1,
                                                    format="rosbag2-sqlite3"))[0]
    out = tmp_path / "ds"
    convert([log], out)
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    left = feats["observation.tactile.left"]
    assert left["dtype"] == "float32" and left["shape"] == [48]
    assert feats[DELTA]["names"] == ["left", "right"]
    assert episode_meta(out)["tactile_arrays"]["observation.tactile.left"]["shape"] == [4, 4, 3]
    grid = grid_of(out, 30)
    raw: dict[str, list[tuple[int, np.ndarray]]] = {"left": [], "right": []}
    with AnyReader([log], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic.startswith("/anyskin/")]
        for conn, t, data in reader.messages(conns):
            m: Any = reader.deserialize(data, conn.msgtype)
            raw[conn.topic.split("/")[2]].append((t, np.asarray(m.data, dtype=np.float32)))
    cols = read_columns(out, ["observation.tactile.left", "observation.tactile.right", RHO])
    per_view = []
    for side in ("left", "right"):
        times = np.array([t for t, _ in raw[side]], dtype=np.int64)
        idx = rawlog.nearest_index(times, grid)
        vals = np.stack([raw[side][i][1] for i in idx])
        np.testing.assert_array_equal(cols[f"observation.tactile.{side}"], vals)
        d = np.r_[0.0, np.abs(np.diff(vals.astype(np.float64), axis=0)).mean(axis=1)]
        per_view.append(rawlog.held(d, np.r_[False, idx[1:] == idx[:-1]]))
    np.testing.assert_allclose(cols[RHO].reshape(-1), np.max(per_view, axis=0), rtol=1e-5, atol=1e-9)
    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    assert man["gate"]["array_views"]["scale"] == 1.0
    r = runner.invoke(app, ["validate", str(out), "--json"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["gate", str(out), "--out", str(tmp_path / "g"), "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    again = read_columns(tmp_path / "g", [RHO])
    np.testing.assert_allclose(again[RHO], cols[RHO], rtol=1e-6, atol=1e-9)


def test_pose_target_topic_as_the_action(tmp_path: Path) -> None:
    """A commanded end-effector pose topic (PoseStamped) is the action of --action target, interpolated onto
    the grid (positions linearly, orientations by slerp)."""
    secs = 2.0

    def target(i: int, t: float) -> tuple[list[float], list[float]]:
        a = 0.4 * t  # a turn about z, linear in time: slerp reproduces it exactly
        return [0.3 + 0.1 * t, -0.2, 0.5 - 0.05 * t], [0.0, 0.0, float(np.sin(a / 2)), float(np.cos(a / 2))]

    log = rigbag.write_bag(tmp_path / "pose", [rigbag.camera("/camera/color/image_raw", 30, secs, 1),
                                               rigbag.joints("/joint_states", PANDA),
                                               rigbag.Stream("/ee_target_pose", "pose", 20.0, target)], secs)
    out = tmp_path / "ds"
    convert([log], out, "--action", "target")
    feats = info(out)["features"]
    assert isinstance(feats, dict)
    assert feats["action"]["names"] == [*(f"ee_{x}_target" for x in ("x", "y", "z", "rx", "ry", "rz")),
                                        "gripper_width_next"]
    t = (grid_of(out, 30) - rigbag.T0) / 1e9
    act = read_columns(out, ["action"])["action"].astype(np.float64)
    t_last = rigbag.times(20.0, secs)[-1] / 1e9 - rigbag.T0 / 1e9
    tc = np.minimum(t, t_last)  # held after the last target
    np.testing.assert_allclose(act[:, :3], np.stack([0.3 + 0.1 * tc, np.full_like(tc, -0.2), 0.5 - 0.05 * tc], 1),
                               atol=1e-6)
    np.testing.assert_allclose(act[:, 3:6], np.stack([0 * tc, 0 * tc, 0.4 * tc], 1), atol=1e-6)
