"""Logs -> one LeRobot dataset: each log is one episode; bad logs are rejected with one clear line while the
good ones still convert."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from tactool.dataset.writer import DatasetWriter, WriterOptions
from tactool.errors import TactoolError
from tactool.ingest import ActionMode, build_episode, iter_frames
from tactool.sources.base import LogSource
from tactool.sync import SyncSettings

DEFAULT_TASK = "teleoperated demonstration"
TASK_TOPICS = ("/task", "task", "/language_instruction", "/instruction")


@dataclass(frozen=True)
class ConvertOptions:
    mapping_file: Path | None = None
    task: str | None = None
    sync: SyncSettings = field(default_factory=SyncSettings)
    action_mode: ActionMode = "ee-next"
    writer: WriterOptions = field(default_factory=WriterOptions)


@dataclass
class ConvertResult:
    out: Path | None
    episodes: list[dict[str, Any]]
    rejected: list[dict[str, str]]
    seconds: float
    gate_seconds: float
    frames: int


class Progress(Protocol):
    def log_started(self, path: Path, index: int, total: int, frames: int) -> None: ...

    def frame_done(self, done: int) -> None: ...

    def log_finished(self, path: Path, error: str | None) -> None: ...


def _episode_json(src: LogSource) -> dict[str, Any]:
    """The folder format's episode.json, as its source parsed it ({} for other formats)."""
    meta = getattr(src, "episode", None)
    return dict(meta) if isinstance(meta, dict) else {}


def log_task(src: LogSource) -> str | None:
    """The task text a log carries: episode.json of a folder, or a std_msgs/String topic such as /task."""
    if src.format == "folder":
        task = _episode_json(src).get("task")
        return str(task) if task else None
    names = {t.name: t.msgtype for t in src.topics()}
    for topic in TASK_TOPICS:
        if names.get(topic, "").endswith("String"):
            for m in src.messages([topic]):
                return str(m.msg.data)
    return None


def _episode_meta(src: LogSource) -> dict[str, Any]:
    meta = _episode_json(src)
    return {k: meta[k] for k in ("operator", "success", "notes") if k in meta}


def convert(logs: list[Path], out: Path, opts: ConvertOptions, progress: Progress | None = None) -> ConvertResult:
    from tactool import mapping as mapping_mod
    from tactool.sources import open_log

    started = time.perf_counter()
    mapping_file = mapping_mod.load_mapping_file(opts.mapping_file) if opts.mapping_file else None
    writer = DatasetWriter(out, opts.writer, opts.sync, opts.action_mode)
    episodes: list[dict[str, Any]] = []
    rejected: list[dict[str, str]] = []
    frames = 0
    try:
        for i, path in enumerate(logs):
            try:
                with open_log(path) as src:
                    mp = mapping_mod.resolve(src.topics(), path, mapping_file)
                    task = opts.task or mp.task or log_task(src) or DEFAULT_TASK
                    ep = build_episode(src, mp.to_dict(), task, opts.sync, opts.action_mode)
                    notes = ep.meta.setdefault("notes", [])
                    for k, v in _episode_meta(src).items():
                        if k == "notes" and v:
                            notes.append(str(v))
                        elif k != "notes":
                            ep.meta[k] = v
                    if progress is not None:
                        progress.log_started(path, i, len(logs), ep.length)
                    rec = writer.write_episode(ep, iter_frames(src, ep),
                                               None if progress is None else progress.frame_done)
                episodes.append(rec)
                frames += ep.length
                if progress is not None:
                    progress.log_finished(path, None)
            except (TactoolError, Exception) as err:  # one bad log must not stop a night's conversion
                msg = str(err) if isinstance(err, TactoolError) else (
                    f"{path}: unexpected {type(err).__name__}: {err} (a tactool bug: please report it)")
                rejected.append({"path": str(path), "error": msg})
                if progress is not None:
                    progress.log_finished(path, msg)
        result_out = writer.close(rejected) if episodes else None
        if result_out is None:
            writer.abort()
    except BaseException:
        writer.abort()
        raise
    return ConvertResult(result_out, episodes, rejected, time.perf_counter() - started, writer.gate_seconds,
                         frames)
