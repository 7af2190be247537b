"""`tactool synth`: deterministic synthetic teleop logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tactool.choices import LogFormat, SynthRobot, SynthTactileType, SynthTaskOrMixed
from tactool.cli.common import JsonOpt, QuietOpt, console, print_json, progress_bar


def synth(
    out_dir: Path = typer.Argument(..., help="Folder to write the logs into (one log per episode)."),
    fmt: Annotated[LogFormat, typer.Option("--format", "-f", help="Container format of the logs.")] = "mcap",
    episodes: int = typer.Option(3, "--num-episodes", "-n", min=1, help="Number of episodes (logs)."),
    seconds: float = typer.Option(10.0, "--seconds", "-s", min=0.5, help="Length of each episode."),
    task: Annotated[SynthTaskOrMixed, typer.Option("--task", "-t", help="The task demonstrated; mixed: each "
                                                   "episode the next task in turn.")] = "peel-cucumber",
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same logs."),
    scale: float = typer.Option(1.0, "--scale", min=0.05, max=1.0,
                                help="Resolution factor (1.0 = 640x480 cameras, 400x700 tactile)."),
    compressed: bool = typer.Option(False, "--compressed", help="Cameras as CompressedImage (JPEG)."),
    cue: bool = typer.Option(False, "--cue", help="A hidden side, felt in the tactile imprint and never seen, "
                             "decides where the object goes (the world model's ablation task)."),
    robot: Annotated[SynthRobot, typer.Option(
        "--robot", help="The arm(s): panda (FrankaState, joint states, gripper, SpaceMouse), arm6 (a 6-axis "
        "arm's /joint_states, /joint_target, /gripper/joint_states; its cameras always compressed) or bimanual "
        "(two Panda arms as JointState with their targets).")] = "panda",
    cameras: int = typer.Option(2, "--cameras", min=1, max=4, help="Number of cameras: third_person, wrist, "
                                "side, top in that order (arm6: wrist first; bimanual: third_person, "
                                "left_wrist, right_wrist, side). Left at 2, arm6 gets 1 and bimanual 3."),
    camera_hz: float = typer.Option(30.0, "--camera-hz", min=1.0, max=120.0,
                                    help="Camera frame rate [Hz]. Left at 30, arm6's is 10."),
    tactile: int = typer.Option(2, "--tactile", min=1, max=3, help="Number of tactile fingertips: left, right, "
                                "thumb."),
    tactile_hz: float = typer.Option(30.0, "--tactile-hz", min=5.0, max=240.0,
                                     help="Tactile frame rate [Hz] (e.g. 25 GelSight Mini, 60 Xense full rate)."),
    tactile_type: Annotated[SynthTactileType, typer.Option(
        "--tactile-type", help="image: gel images on /xense/<name>/rectify; taxel: a magnetometer skin's "
        "(4, 4, 3) float32 field changes on /anyskin/<name>/data.")] = "image",
    ft_hz: float | None = typer.Option(None, "--ft-hz", min=1.0, max=2000.0, help="Add a wrist force/torque "
                                       "sensor (/ft_sensor/wrench, WrenchStamped) at this rate [Hz]."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Write synthetic teleop logs that look like the real rig.

    Examples:

      tactool synth logs/ --format rosbag1 --num-episodes 5 --seconds 20

      tactool synth logs/ --format folder --task mixed --scale 0.5

      tactool synth logs/ --task play-mahjong --cue --num-episodes 40 --seconds 6 --scale 0.25

      tactool synth logs/ --robot arm6 --tactile-type taxel --ft-hz 500
    """
    from tactool.errors import TactoolError
    from tactool.synth import SynthConfig, write_logs

    cfg = SynthConfig(format=fmt, episodes=episodes, seconds=seconds, task=task, seed=seed, scale=scale,
                      compressed=compressed, cue=cue, cameras=cameras, camera_hz=camera_hz, tactile=tactile,
                      tactile_hz=tactile_hz, tactile_type=tactile_type, ft_hz=ft_hz, robot=robot)
    with progress_bar(quiet or as_json) as bar:
        t = bar.add_task(f"synth {fmt}", total=episodes)
        try:
            paths = write_logs(out_dir, cfg, progress=lambda done, total: bar.update(t, completed=done))
        except (ValueError, FileExistsError) as err:
            raise TactoolError(f"{out_dir}: {err}") from err
    if as_json:
        print_json({"logs": [str(p) for p in paths], "config": cfg.__dict__})
    else:
        for p in paths:
            console.print(str(p))
