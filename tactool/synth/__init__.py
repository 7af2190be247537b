"""Deterministic synthetic teleop logs of a Franka Panda rig (two RealSense cameras, two Xense fingertips,
robot state, SpaceMouse), one log per episode, in every container format tactool reads.

Topics (`compressed=False` / `True`; sizes at scale 1):

    /camera_third/color/image_raw[/compressed]   sensor_msgs/Image rgb8 640x480, or CompressedImage JPEG
    /camera_wrist/color/image_raw[/compressed]   (format "rgb8; jpeg compressed bgr8"), 30 Hz
    /xense/left/rectify, /xense/right/rectify    sensor_msgs/Image bgr8 400x700 (W x H), 30 Hz
    /franka_state_controller/franka_states       franka_msgs/FrankaState (ROS1 names in ROS1 bags, the
                                                 lower-case ROS2 names elsewhere), 50 Hz; O_T_EE is
                                                 panda_fk(q), column-major as libfranka
    /franka_state_controller/joint_states        sensor_msgs/JointState panda_joint1..7, 50 Hz
    /franka_gripper/joint_states                 sensor_msgs/JointState panda_finger_joint1/2 (width/2), 30 Hz
    /spacenav/twist                              geometry_msgs/Twist (no header), on change only
    /spacenav/joy                                sensor_msgs/Joy 6 axes + 2 buttons (0 close, 1 open), on change
    /task                                        std_msgs/String: the language instruction, once at the start

The folder format (tactool/schemas/folder-format.md) holds the same content: PNG frames (JPEG cameras when
`compressed`) in third_person/, wrist/, tactile_left/, tactile_right/ with timestamps.csv (log and header
times), robot_state.parquet, spacemouse.csv (the Joy messages) and episode.json {"task": ..., "success": true}.

Timing is a real rig's: jittered 30 Hz capture, a constant clock offset per device in the header stamps, a
transport latency of a few ms to the log time, streams starting within 100 ms of each other, and lost camera
and tactile frames (`drop_rate`). The tactile frames are calibrated to the Dream-Tac paper's gate
statistics for peel-cucumber at scale 1 (see `tactool.synth.tactile.Calibration`).

Other rigs (SynthConfig's cameras, camera_hz, tactile, tactile_hz, tactile_type, ft_hz and robot; their
topics in `tactool.synth.rigs`): up to four cameras, a third tactile finger, other frame rates, magnetometer
skins instead of gel images, a wrist force/torque sensor, a 6-axis arm or two Panda arms. The defaults write
the standard rig's logs above; the folder format holds the standard rig only.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from tactool.synth import rigs
from tactool.synth.config import FORMATS, TASKS, SynthConfig
from tactool.synth.stream import records
from tactool.synth.trajectory import EpisodeTruth, Phase, build_script, truth_from_script
from tactool.synth.writers import WRITERS, prefetch

__all__ = ["FORMATS", "TASKS", "EpisodeTruth", "Phase", "SynthConfig", "episode_truth", "log_name",
           "write_logs"]


def log_name(cfg: SynthConfig, episode: int) -> str:
    """File or folder name of an episode's log: episode_000000.bag / .mcap, or a folder for rosbag2 and
    the folder format."""
    return f"episode_{episode:06d}{WRITERS[cfg.format][0]}"


def episode_truth(cfg: SynthConfig, episode: int) -> EpisodeTruth:
    """The ground truth behind episode `episode` of `cfg`, without rendering anything."""
    cfg.validate()
    if not 0 <= episode < cfg.episodes:
        raise ValueError(f"episode {episode} out of range for {cfg.episodes} episodes")
    return truth_from_script(build_script(cfg, episode))


def write_logs(out_dir: Path, cfg: SynthConfig,
               progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Write cfg.episodes logs into `out_dir` (created; must be empty if it exists) and return their paths.

    `progress(done, total)` is called after each episode. Raises ValueError for a bad config and
    FileExistsError when `out_dir` is a file or a non-empty folder.
    """
    cfg.validate()
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise FileExistsError(f"{out_dir}: output exists and is not an empty folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    _, writer = WRITERS[cfg.format]
    rig = rigs.rig_of(cfg)
    types = rigs.topic_types(rig)
    paths: list[Path] = []
    for ep in range(cfg.episodes):
        path = out_dir / log_name(cfg, ep)
        script = build_script(cfg, ep)
        writer(path, prefetch(records(script, cfg.scale, rig.compressed, cfg.drop_rate, rig)), types)
        paths.append(path)
        if progress is not None:
            progress(ep + 1, cfg.episodes)
    return paths
