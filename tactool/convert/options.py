"""What a conversion is asked to do, and what it reports."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Protocol

from tactool.core.robot_model import RobotModel
from tactool.core.sync import SyncSettings
from tactool.dataset.settings import ConversionSettings
from tactool.dataset.writer import WriterOptions
from tactool.ingest import ActionMode


@dataclass(frozen=True)
class ConvertOptions:
    mapping_file: Path | None = None
    task: str | None = None
    sync: SyncSettings = field(default_factory=SyncSettings)
    action_mode: ActionMode = "auto"
    robot_type: str | None = None  # info.json's robot_type; None: what the log says, else "unknown"
    urdf: Path | None = None  # the end-effector pose from this URDF's forward kinematics
    ee_link: str | None = None  # its end-effector link (default: the end of the longest chain)
    extras: tuple[str, ...] = ()  # what to keep of the robot state beyond the joints: wrench, effort
    writer: WriterOptions = field(default_factory=WriterOptions)
    resume: bool = False  # reuse the finished episodes an interrupted run left
    append: bool = False  # add the logs to the dataset at `out` (logs already in it are skipped)
    salvage: bool = False  # convert the complete part of truncated MCAP files and ROS1 bags
    workers: int = 1  # processes converting logs at once (tactool/convert/pool.py); the result is the same

    def settings(self) -> ConversionSettings:
        """What the episodes' content depends on: a resume, an append or a cluster rerun must match it."""
        from tactool.files import sha256_of

        w = self.writer
        return ConversionSettings(
            gate=w.gate, gate_resize=w.gate_resize, tactile_storage=w.tactile_storage, vcodec=w.vcodec, crf=w.crf,
            phases=w.phases, sync=self.sync, action_mode=self.action_mode, robot_type=self.robot_type,
            mapping_sha256=sha256_of(self.mapping_file)[1] if self.mapping_file else None, task=self.task,
            urdf_sha256=sha256_of(self.urdf)[1] if self.urdf else None, ee_link=self.ee_link, extras=self.extras,
            salvage=self.salvage, image_size=w.image_size, image_fit=w.image_fit, state_with=w.state_with)


@cache
def robot_model(urdf: Path, ee_link: str | None) -> RobotModel:
    """The URDF's model, loaded once per process; MappingError naming the file when it cannot be."""
    from tactool.core.robot_model import RobotModelError, from_urdf
    from tactool.errors import MappingError

    try:
        return from_urdf(urdf, ee_link=ee_link)
    except RobotModelError as err:
        raise MappingError(str(err)) from err


@dataclass
class ConvertResult:
    out: Path | None
    episodes: list[dict[str, Any]]
    rejected: list[dict[str, str]]
    seconds: float
    gate_seconds: float
    frames: int
    skipped: list[dict[str, Any]] = field(default_factory=list)  # already in the dataset appended to
    resumed: int = 0  # episodes taken from an interrupted run
    merge_seconds: float = 0.0  # joining the finished episodes into the dataset


class Progress(Protocol):
    def log_started(self, path: Path, index: int, total: int, frames: int) -> None: ...

    def frame_done(self, done: int) -> None: ...

    def log_finished(self, path: Path, error: str | None) -> None: ...
