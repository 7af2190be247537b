"""Logs -> one LeRobot dataset: each log is one episode; bad logs are rejected with one clear line while the
good ones still convert."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from tactool.convert.onelog import convert_log, reject, take_known
from tactool.convert.options import ConvertOptions, ConvertResult, Progress
from tactool.dataset.writer import DatasetWriter
from tactool.errors import Interrupted
from tactool.files import sha256_of
from tactool.logjob import rejection


def convert(logs: list[Path], out: Path, opts: ConvertOptions, progress: Progress | None = None) -> ConvertResult:
    """Convert `logs` into one dataset at `out`, one episode per log in log order; with `opts.workers` > 1
    the logs convert in that many processes, with the same result."""
    from tactool import mapping as mapping_mod

    started = time.perf_counter()
    mapping_file = mapping_mod.load_mapping_file(opts.mapping_file) if opts.mapping_file else None
    writer = DatasetWriter(out, opts.writer, opts.settings(), resume=opts.resume, append=opts.append)
    res = ConvertResult(None, [], [], 0.0, 0.0, 0)
    try:
        if opts.workers > 1 and len(logs) > 1:
            from tactool.convert.pool import convert_in_pool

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
    res.merge_seconds = writer.merge_seconds
    return res


def _convert_here(logs: list[Path], opts: ConvertOptions, writer: DatasetWriter, res: ConvertResult,
                  mapping_file: dict[str, Any] | None, progress: Progress | None) -> None:
    """The logs one after the other, in this process."""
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

            shard, meta, n, gate_s = convert_log(writer, path, opts, mapping_file, digest,
                                                 writer.stage.root / "salvage", _started,
                                                 None if progress is None else progress.frame_done)
            res.episodes.append(writer.add(shard, meta, path))
            res.frames += n
            res.gate_seconds += gate_s
            if progress is not None:
                progress.log_finished(path, None)
        except Exception as err:  # one bad log must not stop a night's conversion
            reject(res, progress, path, rejection(path, err, opts.salvage))
