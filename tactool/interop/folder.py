"""A dataset -> tactool's folder format (tactool/schemas/folder-format.md), one folder per episode, written to be read
back by tactool/sources/folder.py: PNG frames (lossless, so re-importing gives back exactly the pixels the
dataset holds), robot_state.csv with the end-effector transform, spacemouse.csv and episode.json."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from tactool.core.kinematics import matrix_from_rotvec
from tactool.dataset.schema import SPACEMOUSE
from tactool.errors import DatasetError
from tactool.interop.common import ExportResult, Progress, SourceEpisode, notes_text, run_export
from tactool.sources.folder import EE_COLS, Q_COLS, SPACEMOUSE_AXES, SPACEMOUSE_BUTTONS
from tactool.sources.hdf5 import grid_times


def export_folder(dataset: Path, out: Path, *, episodes: list[int] | None = None, overwrite: bool = False,
                  progress: Progress | None = None) -> ExportResult:
    """Write `out`/episode_NNNNNN/ for each chosen episode (all by default)."""

    def write(ep: SourceEpisode, stage: Path, tick: Callable[[], None]) -> Path:
        folder = stage / f"episode_{ep.index:06d}"
        folder.mkdir()
        _write_episode(ep, folder, tick)
        return folder

    return run_export(dataset, out, episodes, overwrite, write, progress)


def _write_episode(ep: SourceEpisode, folder: Path, tick: Callable[[], None]) -> None:
    import cv2

    n = ep.length
    base = int(ep.meta.get("grid_start_ns") or 0)  # the log's own clock where tactool recorded it
    # Times on tactool's grid, so the re-import samples each row at its own instant (no interpolation).
    times = base + grid_times(n, ep.fps)
    q, width, pos, rot = ep.robot()
    ee = np.zeros((n, 4, 4))
    for i in range(n):
        ee[i, :3, :3] = matrix_from_rotvec(rot[i])
    ee[:, :3, 3] = pos
    ee[:, 3, 3] = 1.0
    robot = pd.DataFrame({"timestamp_ns": times})
    robot[list(Q_COLS)] = q
    robot["gripper_width"] = width
    robot[list(EE_COLS)] = ee.reshape(n, 16)
    robot.to_csv(folder / "robot_state.csv", index=False)  # floats as repr: exact back through read_csv
    if ep.gripper_from_buttons:
        sm = pd.DataFrame({"timestamp_ns": times})
        sm[list(SPACEMOUSE_AXES + SPACEMOUSE_BUTTONS)] = ep.cols[SPACEMOUSE]
        sm.to_csv(folder / "spacemouse.csv", index=False)
    meta = {"task": ep.task, "success": ep.meta.get("success"), "operator": ep.meta.get("operator"),
            "notes": notes_text(ep.meta)}
    (folder / "episode.json").write_text(json.dumps({k: v for k, v in meta.items() if v is not None}, indent=1))
    for role in ep.image_keys:
        (folder / role).mkdir()
        pd.DataFrame({"index": np.arange(n), "timestamp_ns": times}).to_csv(folder / role / "timestamps.csv",
                                                                           index=False)
    for i, frames in enumerate(ep.frames()):
        for role, frame in frames.items():
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(frame[..., ::-1]))  # RGB -> BGR, as OpenCV wants
            if not ok:
                raise DatasetError(f"{ep.root}: cannot PNG-encode {ep.image_keys[role]} of episode {ep.index}, "
                                   f"frame {i}")
            (folder / role / f"{i:06d}.png").write_bytes(buf.tobytes())
        tick()
    if not ep.image_keys:
        for _ in range(n):
            tick()
