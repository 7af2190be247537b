"""The Episode: one log put on the grid. Low-dimensional streams are held as arrays; image streams as a
plan (which message fills each grid frame), so frames are decoded once, in order, while they are written."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

STATE_NAMES: tuple[str, ...] = (
    "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7",
    "gripper_width", "ee_x", "ee_y", "ee_z", "ee_rx", "ee_ry", "ee_rz",
)
SPACEMOUSE_NAMES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw", "button_0", "button_1")


@dataclass
class ImagePlan:
    role: str  # the stream's label: its camera name, or tactile_<name>
    topic: str
    msgtype: str
    msg_index: npt.NDArray[np.int64]  # (N,) message of the topic that fills each grid frame
    skew_ns: npt.NDArray[np.int64]  # (N,) that message's time - grid time
    height: int | None  # from the first message (None for compressed: known after decoding)
    width: int | None
    encoding: str
    stamp_source: str
    stamp_reason: str
    quality: dict[str, Any] = field(default_factory=dict)  # gaps, duplicated, dropped, ...


@dataclass
class Episode:
    source_path: Path
    source_format: str
    mapping: dict[str, Any]
    task: str
    grid_ns: npt.NDArray[np.int64]  # (N,) grid times in the log's clock
    state: npt.NDArray[np.float32]  # (N, len(STATE_NAMES))
    action: npt.NDArray[np.float32]  # (N, A)
    action_names: tuple[str, ...]
    spacemouse: npt.NDArray[np.float32]  # (N, 8) raw axes + buttons, held
    images: dict[str, ImagePlan]  # feature key (observation.images.NAME, observation.tactile.NAME) -> plan
    state_names: tuple[str, ...] = STATE_NAMES  # joints, gripper width, and the end-effector pose where known
    extras: dict[str, tuple[npt.NDArray[np.float32], tuple[str, ...]]] = field(default_factory=dict)  # key ->
    # ((N, D) values, names): observation.wrench, observation.effort
    arrays: dict[str, tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]] = field(default_factory=dict)
    # non-image tactile views: feature key -> ((N, *shape) values on the grid, (N,) message of each)
    meta: dict[str, Any] = field(default_factory=dict)  # stream summaries, notes, operator, success, ...

    def mapping_topic(self, key: str) -> str | None:
        """The topic a feature key came from, per the recorded mapping."""
        m = self.mapping
        name = key.rsplit(".", 1)[-1]
        section = "tactile" if key.startswith("observation.tactile.") else "cameras"
        return (m.get(section) or {}).get(name) or (m.get("roles") or {}).get(
            f"tactile_{name}" if section == "tactile" else name)

    @property
    def length(self) -> int:
        return len(self.grid_ns)

    @property
    def skew_ms(self) -> npt.NDArray[np.float64]:
        """(N,) worst |skew| over image streams per grid frame, in ms."""
        if not self.images:
            return np.zeros(self.length)
        return np.max(np.stack([np.abs(p.skew_ns) for p in self.images.values()]), axis=0) / 1e6
