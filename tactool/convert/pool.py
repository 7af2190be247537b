"""`convert --workers N`: logs convert in N processes at once.

Each worker writes its log's episode as a finished shard into the one staging folder the parent owns (the
same shards a single process writes, tactool/dataset/staging.py). The parent takes the results in log order
and gives each shard its place, so the merged dataset is the one a single process makes: same episode
order, same data, same videos, same meta. Rejected logs are reported in log order too, and a log whose
features differ from the first episode's is refused at its turn, as in one process.

Workers are forked from a fork server, never from this process (a fork of a process with lerobot's encoder
threads running is not safe): the server is a fresh interpreter, idle but for jemalloc's background thread
(fork-safe), that imports lerobot and torch once (~5 CPU-seconds), so N workers do not pay that N times;
where there is no fork server, workers are spawned. They use one torch, OpenCV and BLAS thread each and
split the cores among their video encoders. They ignore SIGINT: on Ctrl-C the parent stops them (SIGTERM,
see _stopped), then drops what was unfinished and keeps the finished shards for --resume, exactly as a
single process does.
"""

from __future__ import annotations

import os
import shutil
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tactool.convert.options import ConvertOptions, ConvertResult, Progress
    from tactool.dataset.writer import DatasetWriter

_THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass
class LogDone:
    """What a worker made of one log."""

    index: int
    digest: tuple[int, str] | None = None
    known: bool = False  # hashed, and that hash is done already: the parent skips or reuses it
    shard: Path | None = None
    meta: dict[str, Any] | None = None
    frames: int = 0
    gate_seconds: float = 0.0
    error: str | None = None  # the rejection line


_worker: dict[str, Any] = {}  # per worker process: options, mapping file, shard writer


def _stopped(signum: int, frame: Any) -> None:
    """SIGTERM from the parent: end the episode being written as any error does (its shard is dropped), skip
    the logs still queued, and exit normally, so the process's resources are released."""
    _worker["stopping"] = True
    raise SystemExit(128 + signum)


def _init(out: Path, opts: ConvertOptions, cores: int) -> None:
    """Once per worker process, before its first log."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group; the parent decides
    signal.signal(signal.SIGTERM, _stopped)
    for k in _THREAD_ENV:
        os.environ[k] = "1"  # for libraries that start thread pools later
    from dataclasses import replace

    import cv2
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (imported once here, not inside the first log)
    import torch

    from tactool import mapping as mapping_mod
    from tactool.dataset.staging import Staging
    from tactool.dataset.writer import ShardWriter

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    _worker["opts"] = opts
    _worker["mapping"] = mapping_mod.load_mapping_file(opts.mapping_file) if opts.mapping_file else None
    _worker["shards"] = ShardWriter(out, Staging.attach(out), replace(opts.writer, cores=cores), opts.settings())


def _convert(index: int, path: Path, known: frozenset[str]) -> LogDone:
    """One log in a worker; a bad log gives its rejection line, never an exception."""
    from tactool.convert.onelog import convert_log
    from tactool.files import sha256_of
    from tactool.logjob import rejection

    opts: ConvertOptions = _worker["opts"]
    shards = _worker["shards"]
    done = LogDone(index)
    if _worker.get("stopping"):
        done.error = "stopped"
        return done
    try:
        if opts.resume or opts.append:  # hash first: the log may be done already
            done.digest = sha256_of(path)
            if done.digest[1] in known:
                done.known = True
                return done
        done.shard, done.meta, done.frames, done.gate_seconds = convert_log(
            shards, path, opts, _worker["mapping"], done.digest, shards.stage.root / f"salvage-{index}")
    except Exception as err:  # one bad log must not stop the others
        done.error = rejection(path, err, opts.salvage)
    return done


def convert_in_pool(logs: list[Path], opts: ConvertOptions, writer: DatasetWriter, res: ConvertResult,
                    progress: Progress | None) -> float:
    """Convert `logs` with opts.workers processes into `writer`'s staging folder, adding the episodes to
    `res` in log order. Returns the workers' gate time (CPU seconds)."""
    from tactool.dataset import lerobot_compat
    from tactool.dataset.writer import available_cores

    lerobot_compat.quiet_encoders()  # the merge runs here, and the muxer talks while it joins the videos
    workers = min(opts.workers, len(logs))
    cores = max(1, (opts.writer.cores or available_cores()) // workers)
    base = writer.base_manifest.get("sources", []) if writer.base is not None else []
    known = frozenset(writer.staged) | frozenset(str(s.get("sha256")) for s in base)
    pool = ProcessPoolExecutor(workers, mp_context=_context(), initializer=_init, initargs=(writer.out, opts, cores))
    gate_seconds = 0.0
    futures: list[Future[LogDone]] = []
    try:
        futures += [pool.submit(_convert, i, p, known) for i, p in enumerate(logs)]
        for path, fut in zip(logs, futures, strict=True):
            done = _result(fut, writer)
            gate_seconds += done.gate_seconds
            _commit(done, path, len(logs), opts, writer, res, progress)
    except BaseException:
        _stop(pool, futures, writer)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return gate_seconds


def _context() -> Any:
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    # imported once in the server, which starts with the first pool of this process and serves every later one
    ctx.set_forkserver_preload(["lerobot.datasets.lerobot_dataset", "cv2", "tactool.convert.onelog", __name__])
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    os.environ.update({k: "1" for k in _THREAD_ENV})  # the server, and the workers it forks, start no BLAS threads
    try:
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return ctx


def _result(fut: Future[LogDone], writer: DatasetWriter) -> LogDone:
    from tactool.errors import DatasetError

    try:
        return fut.result()
    except BrokenProcessPool as err:
        raise DatasetError(f"{writer.out}: a worker process died ({err}; killed, or out of memory? in a script, "
                           "convert(workers=N) must run under `if __name__ == '__main__':`); the finished episodes "
                           f"stay in {writer.stage.root}: run the same command with --resume (and fewer --workers) "
                           "to finish") from err


def _commit(done: LogDone, path: Path, total: int, opts: ConvertOptions, writer: DatasetWriter,
            res: ConvertResult, progress: Progress | None) -> None:
    """Give one log's result its place, at its turn in log order (what one process does for it)."""
    from tactool.convert.onelog import reject, take_known
    from tactool.logjob import rejection

    if done.error is not None:
        reject(res, progress, path, done.error)
        return
    try:
        if done.known:
            assert done.digest is not None
            take_known(writer, res, path, done.digest[1])
        else:
            assert done.shard is not None and done.meta is not None
            if progress is not None:
                progress.log_started(path, done.index, total, done.frames)
                progress.frame_done(done.frames)
            res.episodes.append(writer.add(done.shard, done.meta, path))
            writer.staged[done.meta["sha256"]] = done.meta
            res.frames += done.frames
    except Exception as err:  # features that differ from the first episode's
        reject(res, progress, path, rejection(path, err, opts.salvage))
        return
    if progress is not None:
        progress.log_finished(path, None)


def _stop(pool: ProcessPoolExecutor, futures: list[Future[LogDone]], writer: DatasetWriter) -> None:
    """Stop the workers and wait for them, so nothing writes into the staging folder any more. Each gets
    SIGTERM (see _stopped) and exits once the queue is closed; one that does not within 30 s is killed. A
    shard left unfinished is dropped by the writer's abort, a salvaged copy here."""
    for fut in futures:
        fut.cancel()
    procs = list((getattr(pool, "_processes", None) or {}).values())  # no public way before Python 3.14
    for proc in procs:
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(30)
        if proc.is_alive():
            proc.kill()
            proc.join()
    for d in writer.stage.root.glob("salvage-*"):
        shutil.rmtree(d, ignore_errors=True)
