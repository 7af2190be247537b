"""`tactool synth`: deterministic synthetic teleop logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tactool.choices import LogFormat, SynthTaskOrMixed
from tactool.cli.common import JsonOpt, QuietOpt, console, print_json, progress_bar


def synth(
    out_dir: Path = typer.Argument(..., help="Folder to write the logs into (one log per episode)."),
    fmt: Annotated[LogFormat, typer.Option("--format", "-f", help="Container format of the logs.")] = "mcap",
    episodes: int = typer.Option(3, "--episodes", "-n", min=1, help="Number of episodes (logs)."),
    seconds: float = typer.Option(10.0, "--seconds", "-s", min=0.5, help="Length of each episode."),
    task: Annotated[SynthTaskOrMixed, typer.Option("--task", "-t", help="The task demonstrated; mixed: each "
                                                   "episode the next task in turn.")] = "peel-cucumber",
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same logs."),
    scale: float = typer.Option(1.0, "--scale", min=0.05, max=1.0,
                                help="Resolution factor (1.0 = 640x480 cameras, 400x700 tactile)."),
    compressed: bool = typer.Option(False, "--compressed", help="Cameras as CompressedImage (JPEG)."),
    cue: bool = typer.Option(False, "--cue", help="A hidden side, felt in the tactile imprint and never seen, "
                             "decides where the object goes (the world model's ablation task)."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Write synthetic teleop logs that look like the real rig.

    Examples:

      tactool synth logs/ --format rosbag1 --episodes 5 --seconds 20

      tactool synth logs/ --format folder --task mixed --scale 0.5

      tactool synth logs/ --task play-mahjong --cue --episodes 40 --seconds 6 --scale 0.25
    """
    from tactool.errors import TactoolError
    from tactool.synth import SynthConfig, write_logs

    cfg = SynthConfig(format=fmt, episodes=episodes, seconds=seconds, task=task, seed=seed, scale=scale,
                      compressed=compressed, cue=cue)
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
