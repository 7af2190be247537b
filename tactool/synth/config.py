"""Configuration of the synthetic writer and the per-task parameters of the scripted demonstrations."""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from tactool.choices import LogFormat, SynthRobot, SynthTactileType, SynthTask, values

TASKS: tuple[str, ...] = values(SynthTask)
FORMATS: tuple[str, ...] = values(LogFormat)
ROBOTS: tuple[str, ...] = values(SynthRobot)
TACTILE_TYPES: tuple[str, ...] = values(SynthTactileType)


@dataclass(frozen=True)
class TaskSpec:
    """How one task's demonstrations look. Lengths are metres, times are fractions of the episode."""

    text: str  # the language instruction stored with the episode
    grasp: bool  # the gripper closes on the object at contact (else it presses with a fixed opening)
    object_width: float  # gripper width while holding [m]
    approach: float  # fraction of the episode before contact
    hold: float  # fraction in sustained contact
    stroke: tuple[float, float, float]  # ee motion amplitude in sustained contact (x, y, z) [m]
    strokes: float  # stroke cycles in sustained contact
    slide: float  # tactile imprint slip per unit stroke speed (gain on the calibrated contact activity)
    lift: float  # ee height gained while holding (picking tasks) [m]
    colour: tuple[int, int, int]  # object colour, BGR
    size: tuple[float, float]  # object footprint (length, width) on the table [m]
    height: float  # grasp height above the table [m]


TASK_SPECS: dict[str, TaskSpec] = {
    "peel-cucumber": TaskSpec(
        text="peel the cucumber", grasp=True, object_width=0.040, approach=0.40, hold=0.36,
        stroke=(0.07, 0.0, 0.004), strokes=3.0, slide=1.0, lift=0.0, colour=(40, 140, 40),
        size=(0.22, 0.045), height=0.022),
    "cut-banana": TaskSpec(
        text="cut the banana into slices", grasp=True, object_width=0.012, approach=0.38, hold=0.38,
        stroke=(0.0, 0.0, 0.03), strokes=4.0, slide=0.9, lift=0.0, colour=(40, 210, 235),
        size=(0.18, 0.04), height=0.02),
    "insert-usb": TaskSpec(
        text="insert the usb plug into the port", grasp=True, object_width=0.012, approach=0.42, hold=0.30,
        stroke=(0.0, 0.004, 0.02), strokes=1.5, slide=0.7, lift=0.02, colour=(90, 90, 90),
        size=(0.03, 0.015), height=0.03),
    "play-mahjong": TaskSpec(
        text="pick up the mahjong tile and put it on the pile", grasp=True, object_width=0.022,
        approach=0.36, hold=0.34, stroke=(0.06, 0.03, 0.0), strokes=1.0, slide=0.6, lift=0.05,
        colour=(225, 235, 235), size=(0.03, 0.022), height=0.012),
    "pick-baguette": TaskSpec(
        text="pick up the baguette", grasp=True, object_width=0.055, approach=0.40, hold=0.36,
        stroke=(0.02, 0.0, 0.0), strokes=1.0, slide=0.5, lift=0.12, colour=(60, 130, 190),
        size=(0.35, 0.06), height=0.03),
    "clean-whiteboard": TaskSpec(
        text="wipe the whiteboard clean", grasp=False, object_width=0.010, approach=0.34, hold=0.44,
        stroke=(0.10, 0.06, 0.0), strokes=4.0, slide=1.2, lift=0.0, colour=(245, 245, 245),
        size=(0.30, 0.20), height=0.02),
}


@dataclass(frozen=True)
class SynthConfig:
    """What `write_logs` writes: `episodes` logs of `seconds` each, in one container `format`.

    `task` is one of TASKS or "mixed" (episode i gets TASKS[i % len(TASKS)]). `scale` resizes every image
    (0.25 gives 160x120 cameras and 100x175 tactile frames). `compressed` writes the cameras as JPEG
    CompressedImage. `drop_rate` is the probability that a camera or tactile frame is lost.

    `cue` makes a hidden object property decide the motion, felt but never seen: each episode draws a side
    (+1 or -1); the object's ridge presses the gel near its top or its bottom edge accordingly, while it
    looks the same to both cameras; in sustained contact the object goes that way (+y or -y) and stays.
    The task the world model ablation uses (tactile sensing is needed to move right).

    The rig (see tactool.synth.rigs for topics and types): `cameras` (1-4: third_person, wrist, side, top)
    at `camera_hz`; `tactile` sensors (1-3: left, right, thumb) at `tactile_hz`, as gel images or, with
    `tactile_type="taxel"`, a magnetometer skin's (4, 4, 3) field changes; a wrist force/torque sensor at
    `ft_hz` (None: none); `robot` "panda" (FrankaState, joint states, gripper, SpaceMouse), "arm6" (a 6-axis
    arm's JointState, its commanded targets and a one-joint gripper; `cameras`, `camera_hz` and
    `compressed` left at their defaults give one compressed wrist camera at 10 Hz) or "bimanual" (two Panda
    arms as JointState with their targets; `cameras` left at its default gives the third-person camera and
    both wrist cameras). The defaults are the standard rig.
    """

    format: str = "mcap"
    episodes: int = 1
    seconds: float = 10.0
    task: str = "peel-cucumber"
    seed: int = 0
    scale: float = 1.0
    compressed: bool = False
    drop_rate: float = 0.01
    cue: bool = False
    cameras: int = 2
    camera_hz: float = 30.0
    tactile: int = 2
    tactile_hz: float = 30.0
    tactile_type: SynthTactileType = "image"
    ft_hz: float | None = None
    robot: SynthRobot = "panda"

    def rig_options(self) -> dict[str, object]:
        """The rig fields that differ from the standard rig's."""
        return {name: getattr(self, name) for name, default in RIG_DEFAULTS.items()
                if getattr(self, name) != default}

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.format not in FORMATS:
            raise ValueError(f"unknown format {self.format!r}{_did_you_mean(self.format, FORMATS)}; "
                             f"expected one of {', '.join(FORMATS)}")
        if self.task != "mixed" and self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r}{_did_you_mean(self.task, (*TASKS, 'mixed'))}; "
                             f"expected one of {', '.join(TASKS)} or 'mixed'")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not 0.5 <= self.seconds <= 3600.0:
            raise ValueError(f"seconds must be in [0.5, 3600], got {self.seconds}")
        if not 0.05 <= self.scale <= 2.0:
            raise ValueError(f"scale must be in [0.05, 2], got {self.scale}")
        if not 0.0 <= self.drop_rate < 0.5:
            raise ValueError(f"drop_rate must be in [0, 0.5), got {self.drop_rate}")
        if self.robot not in ROBOTS:
            raise ValueError(f"unknown robot {self.robot!r}{_did_you_mean(self.robot, ROBOTS)}; "
                             f"expected one of {', '.join(ROBOTS)}")
        if self.tactile_type not in TACTILE_TYPES:
            raise ValueError(f"unknown tactile_type {self.tactile_type!r}; expected one of "
                             f"{', '.join(TACTILE_TYPES)}")
        _check_count("cameras", self.cameras, 4)
        _check_count("tactile", self.tactile, 3)
        _check_rate("camera_hz", self.camera_hz, 1.0, 120.0)
        _check_rate("tactile_hz", self.tactile_hz, 5.0, 240.0)
        if self.ft_hz is not None:
            _check_rate("ft_hz", self.ft_hz, 1.0, 2000.0)
        if self.format == "folder" and (extra := self.rig_options()):
            listed = ", ".join(f"{k}={v!r}" for k, v in extra.items())
            raise ValueError(f"format 'folder' holds the standard rig only, not {listed}; write mcap, "
                             "rosbag1, rosbag2-sqlite3 or rosbag2-mcap instead")

    def task_of(self, episode: int) -> str:
        return TASKS[episode % len(TASKS)] if self.task == "mixed" else self.task


RIG_DEFAULTS: dict[str, object] = {"cameras": 2, "camera_hz": 30.0, "tactile": 2, "tactile_hz": 30.0,
                                   "tactile_type": "image", "ft_hz": None, "robot": "panda"}


def _check_count(name: str, value: int, most: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= most:
        raise ValueError(f"{name} must be an integer in [1, {most}], got {value!r}")


def _check_rate(name: str, value: float, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise ValueError(f"{name} must be in [{low:g}, {high:g}] Hz, got {value!r}")


def _did_you_mean(value: str, choices: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(value, choices, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
