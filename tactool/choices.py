"""The values of the library's string options, as Literal types, in a module that imports nothing heavy.

The command line turns each into a checked choice that its --help lists; typer reads them while building
every command, so `tactool --help` would otherwise import numpy, cv2, pandas or torch just to learn a few
words. Where the module that uses a set defines its own copy (tactool.ingest, tactool.core.sync,
tactool.dataset.schema, tactool.latent), tests/test_cli.py checks that the two still agree.
"""

from __future__ import annotations

from typing import Literal, get_args

ActionMode = Literal["auto", "ee-next", "joint-next", "target", "spacemouse"]  # tactool.ingest
StampPolicy = Literal["auto", "header", "log"]  # tactool.core.sync
TactileStorage = Literal["video", "image"]  # tactool.dataset.schema
ImageFit = Literal["pad", "crop"]  # tactool.core.imaging
EncoderName = Literal["wan", "diffusers-kl", "tactool", "pixels"]  # tactool.latent.encoders.ENCODER_NAMES
TsneBackend = Literal["auto", "opentsne", "sklearn"]  # tactool.latent.tsne.BACKENDS

LogFormat = Literal["rosbag1", "rosbag2-sqlite3", "rosbag2-mcap", "mcap", "folder"]
SynthTask = Literal["peel-cucumber", "cut-banana", "insert-usb", "play-mahjong", "pick-baguette",
                    "clean-whiteboard"]
SynthTaskOrMixed = Literal[SynthTask, "mixed"]  # "mixed": episode i gets the i-th task, cycling
SynthRobot = Literal["panda", "arm6", "bimanual"]  # the arm(s) of a synthetic rig (tactool.synth.rigs)
SynthTactileType = Literal["image", "taxel"]  # gel images, or a magnetometer skin's field changes
Compression = Literal["none", "lz4", "zstd"]  # MCAP chunk compression of `tactool record`
Executor = Literal["local", "slurm"]  # datatrove executors of `tactool cluster convert`


def values(choice: object) -> tuple[str, ...]:
    """The strings a Literal allows, nested Literals flattened."""
    out: list[str] = []
    for arg in get_args(choice):
        out.extend(values(arg) if get_args(arg) else [arg])
    return tuple(out)
