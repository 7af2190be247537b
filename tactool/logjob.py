"""The per-log job: open a log (or the salvaged copy of a truncated one), resolve its topic mapping and task,
build its Episode, and stream its grid frames, with the contact gate as a stage of that stream. convert (in
this process and in its worker processes), the viewer's raw-log path and `tactool gate codec-error` all go
through here, so they read a log the same way."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.episode import Episode
from tactool.core.robot_model import RobotModel
from tactool.core.sync import SyncSettings
from tactool.errors import TactoolError
from tactool.ingest import ActionMode, build_episode, iter_frames
from tactool.mapping import TASK_TOPICS
from tactool.sources.base import LogSource

DEFAULT_TASK = "teleoperated demonstration"
Frame = dict[str, npt.NDArray[np.uint8]]  # role -> (H, W, 3) uint8 RGB


def episode_json(src: LogSource) -> dict[str, Any]:
    """The folder format's episode.json, as its source parsed it ({} for other formats)."""
    doc = getattr(src, "episode", None)
    return dict(doc) if isinstance(doc, dict) else {}


def log_task(src: LogSource) -> str | None:
    """The task text a log carries: episode.json of a folder, or a std_msgs/String topic such as /task."""
    if src.format == "folder":
        task = episode_json(src).get("task")
        return str(task) if task else None
    names = {t.name: t.msgtype for t in src.topics()}
    for topic in TASK_TOPICS:
        if names.get(topic, "").endswith("String"):
            for m in src.messages([topic]):
                return str(m.msg.data)
    return None


@contextmanager
def readable(path: Path, salvage: bool, workdir: Path | None) -> Iterator[tuple[Path, dict[str, Any] | None]]:
    """The log to read: the log itself, or with `salvage` the complete part of a truncated one (a repaired
    copy in `workdir`, deleted afterwards) and the report of what was cut."""
    from tactool.sources.salvage import needs_salvage
    from tactool.sources.salvage import salvage as repair

    if not (salvage and needs_salvage(path)):
        yield path, None
        return
    if workdir is None:
        raise TactoolError(f"{path}: salvaging it needs a folder for the repaired copy")
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        report = repair(path, workdir)
        yield report.repaired, report.to_dict()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def rejection(path: Path, err: Exception, salvage: bool) -> str:
    """The one line that reports a rejected log; it points at --salvage for a truncated MCAP or ROS1 bag."""
    from tactool.sources.salvage import needs_salvage

    if isinstance(err, OSError):
        return f"{path}: cannot read it: {err}"
    if not isinstance(err, TactoolError):
        return f"{path}: unexpected {type(err).__name__}: {err} (a tactool bug: please report it)"
    try:
        damaged = not salvage and path.is_file() and needs_salvage(path)
    except (OSError, TactoolError):
        damaged = False
    return f"{err} (--salvage converts its complete part)" if damaged else str(err)


@dataclass
class LogJob:
    path: Path  # the log as given (not a salvaged copy)
    source: LogSource
    episode: Episode
    mapping: dict[str, Any]  # the resolved topic -> role mapping

    def frames(self) -> Iterator[Frame]:
        """The episode's grid frames in order, each used message decoded once."""
        return iter_frames(self.source, self.episode)


@contextmanager
def open_job(path: Path, *, mapping_file: dict[str, Any] | None = None, mapping: dict[str, Any] | None = None,
             task: str | None = None, sync: SyncSettings | None = None, action_mode: ActionMode = "auto",
             salvage: bool = False, workdir: Path | None = None,
             model: RobotModel | None = None, extras: tuple[str, ...] = ()) -> Iterator[LogJob]:
    """One log as an Episode, open for its frames while the block runs. The mapping is resolved from the
    log's topics (and `mapping_file`, a loaded mapping file), or given already resolved (`mapping`, as an
    episode record keeps it). The task: `task`, else the mapping file's, else the log's own, else the
    default. Episode metadata a folder log carries (operator, success, notes) and what --salvage cut go
    into the episode's meta."""
    from tactool import mapping as mapping_mod
    from tactool.sources import open_log

    with readable(path, salvage, workdir) as (log, cut), open_log(log) as src:
        mp_task = None
        if mapping is None:
            mp = mapping_mod.resolve(src.topics(), path, mapping_file)
            mapping, mp_task = mp.to_dict(), mp.task
        name = task or mp_task or log_task(src) or DEFAULT_TASK
        ep = build_episode(src, mapping, name, sync or SyncSettings(), action_mode, model, extras)
        notes = ep.meta.setdefault("notes", [])
        carried = episode_json(src)
        for k in ("operator", "success", "notes"):
            if k not in carried:
                continue
            if k == "notes":
                if carried[k]:
                    notes.append(str(carried[k]))
            else:
                ep.meta[k] = carried[k]
        if cut is not None:
            ep = replace(ep, source_path=path)  # the episode comes from the log, not the copy
            ep.meta["salvaged"] = cut
            notes.append(f"salvaged: {cut['reason']}")
        yield LogJob(path, src, ep, mapping)
