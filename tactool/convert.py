"""Logs -> one LeRobot dataset: each log is one episode; bad logs are rejected with one clear line while the
good ones still convert."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from tactool.dataset.writer import DatasetWriter, ShardWriter, WriterOptions
from tactool.errors import Interrupted, TactoolError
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
    resume: bool = False  # reuse the finished episodes an interrupted run left
    append: bool = False  # add the logs to the dataset at `out` (logs already in it are skipped)
    salvage: bool = False  # convert the complete part of truncated MCAP files and ROS1 bags
    workers: int = 1  # processes converting logs at once (tactool/scale/pool.py); the result is the same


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


def _job(opts: ConvertOptions) -> dict[str, Any]:
    """The settings beyond the writer's that decide what an episode holds (a resume must repeat them)."""
    from tactool.dataset.writer import sha256_of

    return {"mapping_sha256": sha256_of(opts.mapping_file)[1] if opts.mapping_file else None, "task": opts.task,
            "salvage": opts.salvage}


@contextmanager
def _readable(path: Path, salvage: bool, workdir: Path) -> Iterator[tuple[Path, dict[str, Any] | None]]:
    """The log to read: the log itself, or with --salvage the complete part of a truncated one (a repaired
    copy in the staging folder, deleted afterwards) and the report of what was cut."""
    from tactool.sources.salvage import needs_salvage
    from tactool.sources.salvage import salvage as repair

    if not (salvage and needs_salvage(path)):
        yield path, None
        return
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        report = repair(path, workdir)
        yield report.repaired, report.to_dict()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def _hint(path: Path, msg: str, salvage: bool) -> str:
    """Point at --salvage when the log is a truncated MCAP or ROS1 bag."""
    from tactool.sources.salvage import needs_salvage

    try:
        damaged = not salvage and path.is_file() and needs_salvage(path)
    except (OSError, TactoolError):
        damaged = False
    return f"{msg} (--salvage converts its complete part)" if damaged else msg


def convert_log(shards: ShardWriter, path: Path, opts: ConvertOptions, mapping_file: Any,
                digest: tuple[int, str] | None, workdir: Path, started: Callable[[int], None] | None = None,
                on_frame: Callable[[int], None] | None = None) -> tuple[Path, dict[str, Any], int]:
    """One log -> one finished shard in the staging folder: (shard, its shard.json, frames). Raises for a bad
    log. `workdir` holds a salvaged copy for the time of the conversion; `started(frames)` is called once
    the grid is known. The same code runs in this process and in the workers of `--workers`."""
    from tactool import mapping as mapping_mod
    from tactool.sources import open_log

    with _readable(path, opts.salvage, workdir) as (readable, cut), open_log(readable) as src:
        mp = mapping_mod.resolve(src.topics(), path, mapping_file)
        task = opts.task or mp.task or log_task(src) or DEFAULT_TASK
        ep = build_episode(src, mp.to_dict(), task, opts.sync, opts.action_mode)
        notes = ep.meta.setdefault("notes", [])
        for k, v in _episode_meta(src).items():
            if k == "notes" and v:
                notes.append(str(v))
            elif k != "notes":
                ep.meta[k] = v
        if cut is not None:
            ep = replace(ep, source_path=path)  # the episode comes from the log, not the copy
            ep.meta["salvaged"] = cut
            notes.append(f"salvaged: {cut['reason']}")
        if started is not None:
            started(ep.length)
        shard, meta = shards.write_shard(ep, iter_frames(src, ep), on_frame, digest)
    return shard, meta, ep.length


def rejection(path: Path, err: Exception, salvage: bool) -> str:
    """The one line that reports a rejected log."""
    if isinstance(err, OSError):
        return f"{path}: cannot read it: {err}"
    if isinstance(err, TactoolError):
        return _hint(path, str(err), salvage)
    return f"{path}: unexpected {type(err).__name__}: {err} (a tactool bug: please report it)"


def take_known(writer: DatasetWriter, res: ConvertResult, path: Path, sha: str) -> bool:
    """A log already in the dataset appended to (skipped) or finished by an interrupted run (reused)."""
    if (known := writer.in_base(sha)) is not None:
        res.skipped.append({"path": str(path), "reason": f"already in {writer.out} as episode {known}"})
        return True
    if (rec := writer.reuse(sha, path)) is not None:
        res.episodes.append(rec)
        res.frames += int(rec["length"])
        res.resumed += 1
        return True
    return False


def convert(logs: list[Path], out: Path, opts: ConvertOptions, progress: Progress | None = None) -> ConvertResult:
    """Convert `logs` into one dataset at `out`, one episode per log in log order; with `opts.workers` > 1
    the logs convert in that many processes, with the same result."""
    from tactool import mapping as mapping_mod

    started = time.perf_counter()
    mapping_file = mapping_mod.load_mapping_file(opts.mapping_file) if opts.mapping_file else None
    writer = DatasetWriter(out, opts.writer, opts.sync, opts.action_mode, job=_job(opts), resume=opts.resume,
                           append=opts.append)
    res = ConvertResult(None, [], [], 0.0, 0.0, 0)
    try:
        if opts.workers > 1 and len(logs) > 1:
            from tactool.scale.pool import convert_in_pool

            res.gate_seconds = convert_in_pool(logs, opts, writer, res, progress)
        else:
            _convert_here(logs, opts, writer, res, mapping_file, progress)
        if res.episodes:
            res.out = writer.close(res.rejected)
        else:
            writer.abort()
    except KeyboardInterrupt as err:
        writer.abort()
        kept = writer.kept
        raise Interrupted(f"interrupted: {kept} finished episode(s) kept in {writer.stage.root}; run the same "
                          "command with --resume to finish" if kept else "interrupted: nothing written") from err
    except BaseException:
        writer.abort()
        raise
    res.seconds = time.perf_counter() - started
    res.gate_seconds += writer.gate_seconds
    res.merge_seconds = writer.merge_seconds
    return res


def _convert_here(logs: list[Path], opts: ConvertOptions, writer: DatasetWriter, res: ConvertResult,
                  mapping_file: Any, progress: Progress | None) -> None:
    """The logs one after the other, in this process."""
    from tactool.dataset.writer import sha256_of

    for i, path in enumerate(logs):
        try:
            digest = None
            if opts.resume or opts.append:  # hash first: the log may be done already
                digest = sha256_of(path)
                if take_known(writer, res, path, digest[1]):
                    continue

            def _started(n: int, path: Path = path, i: int = i) -> None:
                if progress is not None:
                    progress.log_started(path, i, len(logs), n)

            shard, meta, n = convert_log(writer, path, opts, mapping_file, digest, writer.stage.root / "salvage",
                                         _started, None if progress is None else progress.frame_done)
            res.episodes.append(writer.add(shard, meta, path))
            res.frames += n
            if progress is not None:
                progress.log_finished(path, None)
        except Exception as err:  # one bad log must not stop a night's conversion
            reject(res, progress, path, rejection(path, err, opts.salvage))


def reject(res: ConvertResult, progress: Progress | None, path: Path, msg: str) -> None:
    """Record a rejected log (in log order) and report it."""
    res.rejected.append({"path": str(path), "error": msg})
    if progress is not None:
        progress.log_finished(path, msg)
