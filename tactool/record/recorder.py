"""The recording loop: devices in threads, one writer, the live view, episode control and the check.

Drivers run from the first episode's start to the end of the session and hand their messages to one
queue; the writer thread puts those received while an episode is recording (host receive time from its
start to its stop) into that episode's file and its monitor, and shows the SpaceMouse buttons to the
control. The queue is bounded, so a writer that falls behind holds the devices back instead of growing
without limit; their own buffers then drop frames, which the monitor reports.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol, cast

from tactool.choices import Compression
from tactool.errors import TactoolError
from tactool.messages.records import TOPIC_TASK, Record
from tactool.record.control import Control, Event
from tactool.record.drivers.base import IMAGE_TOPICS, DeviceError, Driver, StreamSpec
from tactool.record.mcapfile import CHECK_METADATA, PART, EpisodeFile
from tactool.record.monitor import Monitor
from tactool.record.rig import Rig
from tactool.sources.mcap import EPISODE_METADATA

LOG_FILE = "recording.jsonl"  # one line per episode: file, kept, task, operator, success, check
DISCARDED = "discarded"  # discarded episodes go here as *.mcap.discarded (convert does not read them)
TACTILE_TOPICS = (IMAGE_TOPICS["tactile_left"], IMAGE_TOPICS["tactile_right"])


class RecordError(TactoolError):
    """The recording cannot go on."""


@dataclass(frozen=True)
class RecordOptions:
    out: Path
    task: str | None = None
    operator: str | None = None
    episodes: int | None = None  # record this many with no person at the controls (each `seconds` long)
    seconds: float | None = None  # each episode's length (with episodes) or its longest (interactive)
    chunk_bytes: int = 1 << 20
    flush_s: float = 1.0
    compression: Compression = "none"
    preview: str | None = None  # "spawn" (the Rerun viewer) or an .rrd path to save the preview to


@dataclass
class EpisodeResult:
    index: int
    path: Path  # where the file is now (.mcap kept, discarded/…, or .mcap.part if it could not be finished)
    kept: bool
    task: str | None
    operator: str | None
    success: bool | None
    started: str  # ISO time
    check: dict[str, Any]
    interrupted: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"episode": self.index, "file": str(self.path), "kept": self.kept, "task": self.task,
                "operator": self.operator, "success": self.success, "started": self.started,
                "interrupted": self.interrupted, "check": self.check}


class Ui(Protocol):
    def status(self, text: str) -> None: ...

    def warn(self, text: str) -> None: ...

    def rows(self, title: str, rows: list[dict[str, Any]]) -> None: ...

    def episode(self, result: EpisodeResult) -> None: ...


@dataclass
class _Active:
    index: int
    file: EpisodeFile
    monitor: Monitor
    start_ns: int
    task: str | None
    stop_ns: int | None = None
    error: str | None = None


@dataclass
class _Pending:
    """A stopped episode whose outcome (y/n) may still come, before the next start."""

    result: EpisodeResult
    file: EpisodeFile
    write_failed: bool = False  # the file cannot be finished: it stays .part as it is


class _Marker:
    def __init__(self) -> None:
        self.reached = threading.Event()


def next_index(out: Path) -> int:
    """The first episode number after every episode file already in `out` (kept, interrupted, discarded)."""
    names = [p.name for p in out.glob("episode_*.mcap*")] + [p.name for p in (out / DISCARDED).glob("episode_*")]
    numbers = [int(n[8:14]) for n in names if n[8:14].isdigit()]
    return max(numbers) + 1 if numbers else 0


class Recorder:
    def __init__(self, rig: Rig, opts: RecordOptions, control: Control, ui: Ui) -> None:
        self.rig, self.opts, self.control, self.ui = rig, opts, control, ui
        self.streams: list[StreamSpec] = [s for d in rig.drivers for s in d.streams]
        topics = [s.topic for s in self.streams]
        if len(set(topics)) != len(topics):
            raise RecordError(f"{rig.name}: two devices publish the same topic")
        self.tactile = {s.topic for s in self.streams if s.topic in TACTILE_TOPICS}
        self._queue: queue.Queue[Record | _Marker | None] = queue.Queue(maxsize=512)
        self._stop = threading.Event()
        self._active: _Active | None = None
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._failed: dict[str, str] = {}
        self._preview: Any = None
        self._teleop: Any = None
        self.results: list[EpisodeResult] = []

    # -- session ------------------------------------------------------------------------------------------

    def run(self) -> list[EpisodeResult]:
        out = self.opts.out
        if self.rig.teleop is not None:
            self._teleop = self._make_teleop(self.rig.teleop)
        if self.opts.preview:
            from tactool.record.preview import Preview

            self._preview = Preview(self.opts.preview)
        self._open_devices()  # a missing device stops here, before anything is written
        out.mkdir(parents=True, exist_ok=True)
        for part in sorted(out.glob(f"episode_*.mcap{PART}")):
            self.ui.warn(f"{part} is an interrupted recording; `tactool convert --salvage {part}` reads its "
                         "complete part")
        if self._teleop is not None:
            self._teleop.start(self._stop)
        writer = threading.Thread(target=self._write_loop, name="record-writer", daemon=True)
        writer.start()
        for d in self.rig.drivers:
            t = threading.Thread(target=self._run_driver, args=(d,), name=f"record-{d.name}", daemon=True)
            t.start()
            self._threads.append(t)
        pending: _Pending | None = None
        index = next_index(out)
        recorded = 0
        try:
            while self.opts.episodes is None or recorded < self.opts.episodes:
                if self.opts.episodes is None:
                    go, pending = self._wait_start(pending)
                    if not go:
                        break
                elif pending is not None:
                    self._finalize(pending, None)
                    pending = None
                active = self._start(index)
                result, keep_going = self._record(active)
                index, recorded = index + 1, recorded + 1
                pending = _Pending(result, active.file, active.error is not None)
                if not keep_going or active.error:
                    break
        finally:
            if pending is not None:
                self._finalize(pending, None)
            self._shutdown(writer)
        return self.results

    def _open_devices(self) -> None:
        opened: list[Driver] = []
        try:
            for d in self.rig.drivers:
                d.open()
                opened.append(d)
        except BaseException:
            for d in opened:
                _close_quietly(d)
            if self._preview is not None:
                self._preview.close()
            raise

    def _run_driver(self, d: Driver) -> None:
        try:
            d.run(self._emit, self._stop, self.rig.clock)
        except Exception as err:  # a device that fails mid-session is reported, the others go on
            reason = str(err) if isinstance(err, DeviceError) else f"{type(err).__name__}: {err}"
            self._failed[d.name] = reason
            self.ui.warn(f"{d.name} failed: {reason}")
            with self._lock:
                if self._active is not None:
                    self._active.monitor.fail(d.name, reason)

    def _make_teleop(self, settings: dict[str, Any]) -> Any:
        from tactool.record.drivers.robot import RobotDriver
        from tactool.record.teleop import Teleop

        robots = [d for d in self.rig.drivers if isinstance(d, RobotDriver)]
        if not robots:  # the rig file's check lets only a robot driver play the robot role
            raise RecordError(f"{self.rig.name}: teleop needs a robot driver")
        return Teleop.from_settings(cast(RobotDriver, robots[0]).robot, settings, self.ui.warn)

    def _emit(self, rec: Record) -> None:
        if self._teleop is not None:
            self._teleop.observe(rec)  # at once, not behind the writer's queue
        self._queue.put(rec)

    def _shutdown(self, writer: threading.Thread) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
            if t.is_alive():
                self.ui.warn(f"{t.name.removeprefix('record-')} did not stop within 5 s")
        if self._teleop is not None:
            self._teleop.join(timeout=5.0)
        self._queue.put(None)
        writer.join(timeout=30.0)
        for d in self.rig.drivers:
            _close_quietly(d)
        if self._preview is not None:
            self._preview.close()

    # -- one episode --------------------------------------------------------------------------------------

    def _wait_start(self, pending: _Pending | None) -> tuple[bool, _Pending | None]:
        self.ui.status("ready: space or s starts an episode, q quits")
        while True:
            while (ev := self.control.next()) is not None:
                if ev in (Event.SUCCESS, Event.FAILURE) and pending is not None:
                    self._finalize(pending, ev is Event.SUCCESS)
                    pending = None
                elif ev is Event.TOGGLE:
                    if pending is not None:
                        self._finalize(pending, None)
                    return True, None
                elif ev is Event.QUIT:
                    return False, pending
            if self._stop.wait(0.05):
                return False, pending

    def _start(self, index: int) -> _Active:
        self.rig.begin_episode(index)
        task = self.opts.task or self.rig.default_task()
        start_ns = self.rig.clock.now_ns()
        path = self.opts.out / f"episode_{index:06d}.mcap"
        if path.exists():
            raise RecordError(f"{path} exists: episodes are never overwritten")
        file = EpisodeFile(path, self.streams, self.opts.chunk_bytes, self.opts.flush_s, self.opts.compression)
        monitor = Monitor(self.streams, self.tactile, start_ns, live_warnings=self.rig.paced)
        for device, why in self._failed.items():  # failed earlier in the session: this episode lacks it too
            monitor.fail(device, why)
        active = _Active(index, file, monitor, start_ns, task)
        with self._lock:
            self._active = active
        if task:
            self._queue.put(Record(TOPIC_TASK, "task", start_ns, start_ns, 0, "", task))
        self.rig.go()
        return active

    def _record(self, act: _Active) -> tuple[EpisodeResult, bool]:
        started = datetime.now(UTC).isoformat(timespec="seconds")
        t0 = time.monotonic()
        kept, success, keep_going, interrupted = True, None, True, False
        title = f"episode {act.index}"
        self.ui.status(f"recording {title}" + ("" if self.opts.episodes else " (space/s keep, d discard, q quit)"))
        try:
            while True:
                rows, warnings = act.monitor.live()
                for w in warnings:
                    self.ui.warn(f"{title}: {w}")
                self.ui.rows(f"{title} · {time.monotonic() - t0:5.1f} s", rows)
                ev = self.control.next()
                while ev in (Event.SUCCESS, Event.FAILURE):
                    success = ev is Event.SUCCESS
                    ev = self.control.next()
                if ev is Event.DISCARD:
                    kept = False
                    break
                if ev is Event.TOGGLE:
                    break
                if ev is Event.QUIT:
                    keep_going = False
                    break
                if act.error is not None:
                    break
                if self.rig.paced and self.opts.seconds is not None and time.monotonic() - t0 >= self.opts.seconds:
                    break
                if self.rig.finished():
                    break
                time.sleep(0.1 if self.rig.paced else 0.01)
        except KeyboardInterrupt:
            interrupted, keep_going = True, False
        act.stop_ns = self.rig.clock.now_ns() if self.rig.paced else None
        self._drain()
        with self._lock:
            self._active = None
        last = [s.last_ns for s in act.monitor.stats.values() if s.last_ns is not None]
        check = act.monitor.check(max([act.stop_ns or 0, *last]))
        if interrupted:
            check["warnings"].append("interrupted (Ctrl-C): kept as recorded up to then")
            check["status"] = "error" if check["problems"] else "warning"
        if act.error is not None:
            check["problems"].append(f"writing failed: {act.error}")
            check["status"] = "error"
        result = EpisodeResult(act.index, act.file.part, kept, act.task, self.opts.operator or self.rig.operator,
                               success, started, check, interrupted)
        return result, keep_going

    def _drain(self) -> None:
        """Wait until the writer has taken everything queued before now."""
        marker = _Marker()
        self._queue.put(marker)
        while not marker.reached.wait(0.5):
            if self._stop.is_set():
                return

    def _finalize(self, pending: _Pending, success: bool | None) -> None:
        """Write the metadata and the summary, then keep (rename) or discard (move) the file."""
        r = pending.result
        if success is not None:
            r.success = success
        meta: dict[str, Any] = {"task": r.task or "", "operator": r.operator or "", "started": r.started,
                                "episode": r.index, "rig": self.rig.name}
        if r.success is not None:
            meta["success"] = "true" if r.success else "false"
        if pending.write_failed:
            pending.file.abort()  # the disk refused: leave the .part as it is, nothing renamed
        else:
            pending.file.finish({EPISODE_METADATA: meta, CHECK_METADATA: {"json": json.dumps(r.check)}})
            target = pending.file.path
            if not r.kept:
                (self.opts.out / DISCARDED).mkdir(exist_ok=True)
                target = self.opts.out / DISCARDED / (pending.file.path.name + ".discarded")
            if target.exists():
                raise RecordError(f"{target} exists: episodes are never overwritten")
            pending.file.part.rename(target)
            r.path = target
        with (self.opts.out / LOG_FILE).open("a") as fh:
            fh.write(json.dumps(r.to_json()) + "\n")
        self.results.append(r)
        self.ui.episode(r)

    # -- the writer thread --------------------------------------------------------------------------------

    def _write_loop(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                act = self._active
                if act is not None and act.error is None:
                    self._guard(act, act.file.tick)
                continue
            if item is None:
                return
            if isinstance(item, _Marker):
                item.reached.set()
                continue
            act = self._active
            try:
                self.control.observe(item)
                if act is None or item.log_ns < act.start_ns or (act.stop_ns is not None
                                                                  and item.log_ns >= act.stop_ns):
                    continue
                if act.error is None:
                    act.file.write(item)
                    act.monitor.add(item)
                    if self._preview is not None:
                        self._preview.log(item)
            except Exception as err:  # the writer must go on draining the queue, or the devices block
                where = f"{act.file.part}, topic {item.topic}" if act is not None else item.topic
                if act is not None:
                    act.error = f"{where}: {type(err).__name__}: {err}"
                else:
                    self.ui.warn(f"{where}: {type(err).__name__}: {err}")

    @staticmethod
    def _guard(act: _Active, fn: Any) -> None:
        try:
            fn()
        except OSError as err:
            act.error = f"{act.file.part}: {err}"


def _close_quietly(d: Driver) -> None:
    with contextlib.suppress(Exception):  # closing one device must not keep the others open
        d.close()
