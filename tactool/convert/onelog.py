"""One log -> one finished shard in the staging folder: the same code in this process and in the worker
processes of `convert --workers` (tactool.convert.pool)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from tactool.convert.options import ConvertOptions, ConvertResult, Progress, robot_model
from tactool.core.gate import GateStage
from tactool.dataset.writer import DatasetWriter, ShardWriter
from tactool.logjob import open_job


def convert_log(shards: ShardWriter, path: Path, opts: ConvertOptions, mapping_file: dict[str, Any] | None,
                digest: tuple[int, str] | None, workdir: Path, started: Callable[[int], None] | None = None,
                on_frame: Callable[[int], None] | None = None) -> tuple[Path, dict[str, Any], int, float]:
    """(shard, its shard.json, frames, gate CPU seconds). Raises for a bad log. `workdir` holds a salvaged
    copy for the time of the conversion; `started(frames)` is called once the grid is known."""
    w = opts.writer
    model = robot_model(opts.urdf, opts.ee_link) if opts.urdf is not None else None
    with open_job(path, mapping_file=mapping_file, task=opts.task, sync=opts.sync, action_mode=opts.action_mode,
                  salvage=opts.salvage, workdir=workdir, model=model, extras=opts.extras) as job:
        if started is not None:
            started(job.episode.length)
        gate = GateStage(w.gate, w.gate_resize)
        shard, meta = shards.write_shard(job.episode, gate(job.frames(), job.episode.arrays), on_frame, digest)
    return shard, meta, job.episode.length, gate.seconds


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


def reject(res: ConvertResult, progress: Progress | None, path: Path, msg: str) -> None:
    """Record a rejected log (in log order) and report it."""
    res.rejected.append({"path": str(path), "error": msg})
    if progress is not None:
        progress.log_finished(path, msg)
