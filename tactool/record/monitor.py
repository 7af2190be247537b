"""Per-stream rates, drops and stalls while recording, and the quick check after each episode.

The live view works on the host's monotonic clock (when messages arrive); the check works on the recorded
receive times, so it says the same when read back from the file. Contact is judged with the ingest's own
frame difference (tactool.core.gate.frame_delta) between consecutive frames of each tactile stream: the episode
touched something when delta reached the gate's midpoint m at least once.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.gate import GateParams, frame_delta
from tactool.messages.records import Record
from tactool.record.drivers.base import StreamSpec

MIN_STALL_S = 0.25  # a stream is stalled after max(MIN_STALL_S, STALL_PERIODS periods) without a message
STALL_PERIODS = 5
FIRST_MESSAGE_S = 1.0  # the first message of an episode may take this long (a device's pipeline filling)
LOW_RATE = 0.8  # a live rate below this share of the nominal one is reported
CHECK_RATE = 0.9  # the episode's mean rate below this share of the nominal one is a warning
CHECK_DROPS = 0.05  # more dropped frames than this share is a warning


def stall_after_s(spec: StreamSpec) -> float:
    return max(MIN_STALL_S, STALL_PERIODS / spec.rate_hz) if spec.rate_hz else float("inf")


@dataclass
class StreamStats:
    spec: StreamSpec
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    last_seq: int | None = None
    dropped: int = 0
    gap_max_s: float = 0.0
    stalls: list[tuple[float, float]] = field(default_factory=list)  # (start s from the episode start, length s)
    last_wall: float | None = None
    recent: deque[float] = field(default_factory=lambda: deque(maxlen=400))  # wall arrival times
    warned_stall: bool = False
    warned_rate: bool = False
    delta_max: float = 0.0  # tactile streams: the largest frame difference
    contact_frames: int = 0  # tactile streams: frames whose difference reached the gate's midpoint
    prev_frame: npt.NDArray[np.uint8] | None = None


class Monitor:
    """Fed by the writer with every recorded message; read by the live view and the check."""

    def __init__(self, streams: list[StreamSpec], tactile_topics: set[str], start_ns: int,
                 gate: GateParams | None = None, live_warnings: bool = True) -> None:
        self.start_ns = start_ns
        self.live_warnings = live_warnings  # off when messages do not arrive in real time (replays)
        self.gate = gate or GateParams()
        self.started_wall = time.monotonic()
        self.tactile = tactile_topics
        self.stats = {s.topic: StreamStats(s) for s in streams}
        self.failures: dict[str, str] = {}  # device -> why it failed during the episode
        self._lock = threading.Lock()

    def add(self, rec: Record) -> None:
        st = self.stats.get(rec.topic)
        if st is None:
            return
        now = time.monotonic()
        with self._lock:
            rate = st.spec.rate_hz
            if st.last_ns is not None and rate:
                gap = (rec.log_ns - st.last_ns) / 1e9
                st.gap_max_s = max(st.gap_max_s, gap)
                missed = round(gap * rate) - 1 if gap > 1.5 / rate else 0
                if st.spec.image and st.last_seq is not None and rec.seq > st.last_seq:
                    missed = max(missed, rec.seq - st.last_seq - 1)  # the device's frame counter skipped
                st.dropped += max(missed, 0)
                if gap > stall_after_s(st.spec):
                    st.stalls.append(((st.last_ns - self.start_ns) / 1e9, gap))
            st.count += 1
            st.first_ns = rec.log_ns if st.first_ns is None else st.first_ns
            st.last_ns, st.last_seq, st.last_wall = rec.log_ns, rec.seq, now
            st.recent.append(now)
        if rec.topic in self.tactile and rec.kind == "image":
            self._contact(st, rec.data)

    def _contact(self, st: StreamStats, frame: npt.NDArray[np.uint8]) -> None:
        if st.prev_frame is not None and st.prev_frame.shape == frame.shape:
            d = frame_delta(st.prev_frame, frame)
            st.delta_max = max(st.delta_max, d)
            st.contact_frames += int(d >= self.gate.m)
        st.prev_frame = frame

    def fail(self, device: str, reason: str) -> None:
        with self._lock:
            self.failures[device] = reason

    def live(self) -> tuple[list[dict[str, Any]], list[str]]:
        """Rows for the live table (rate over the last second) and the warnings that just began."""
        now = time.monotonic()
        rows: list[dict[str, Any]] = []
        warnings: list[str] = []
        with self._lock:
            for topic, st in self.stats.items():
                rate = st.spec.rate_hz
                recent = sum(1 for t in st.recent if now - t <= 1.0)
                silent = now - (st.last_wall if st.last_wall is not None else self.started_wall)
                limit = stall_after_s(st.spec) if st.last_wall is not None else max(FIRST_MESSAGE_S,
                                                                                    stall_after_s(st.spec))
                stalled = rate is not None and silent > limit
                if stalled and not st.warned_stall:
                    warnings.append(f"{topic} stalled: no message for {silent:.2f} s (expected {rate:g} Hz)")
                elif st.warned_stall and not stalled:
                    warnings.append(f"{topic} delivers again after a stall")
                st.warned_stall = stalled
                low = (rate is not None and not stalled and now - self.started_wall > 2.0
                       and sum(1 for t in st.recent if now - t <= 2.0) / 2.0 < LOW_RATE * rate)
                if low and not st.warned_rate:
                    warnings.append(f"{topic} below its rate: {recent:d} Hz of {rate:g} Hz")
                st.warned_rate = low
                rows.append({"topic": topic, "rate_hz": recent, "nominal_hz": rate, "count": st.count,
                             "dropped": st.dropped, "stalled": stalled})
        return rows, warnings if self.live_warnings else []

    def check(self, end_ns: int) -> dict[str, Any]:
        """The quick check of the finished episode: every stream present, rates, drops, stalls, contact."""
        problems: list[str] = []
        warnings: list[str] = []
        streams: dict[str, Any] = {}
        seconds = max((end_ns - self.start_ns) / 1e9, 1e-9)
        with self._lock:
            for topic, st in self.stats.items():
                rate = st.spec.rate_hz
                span = ((st.last_ns or 0) - (st.first_ns or 0)) / 1e9
                mean = (st.count - 1) / span if st.count > 1 and span > 0 else None
                row: dict[str, Any] = {"count": st.count, "rate_hz": None if mean is None else round(mean, 2),
                                       "nominal_hz": rate, "dropped": st.dropped,
                                       "longest_gap_s": round(st.gap_max_s, 3),
                                       "stalls": [{"at_s": round(a, 3), "seconds": round(b, 3)} for a, b in st.stalls]}
                streams[topic] = row
                if st.count == 0:
                    problems.append(f"{topic}: no message recorded")
                    continue
                if rate is None:
                    continue
                if mean is not None and mean < CHECK_RATE * rate:
                    warnings.append(f"{topic}: {mean:.1f} Hz on average, nominal {rate:g} Hz")
                expected = st.count + st.dropped
                if st.dropped and st.dropped > CHECK_DROPS * expected:
                    warnings.append(f"{topic}: {st.dropped} of {expected} frames dropped")
                for at, length in st.stalls:
                    warnings.append(f"{topic}: stalled for {length:.2f} s at {at:.2f} s")
            tactile = {t: {"delta_max": round(self.stats[t].delta_max, 6),
                           "contact_frames": self.stats[t].contact_frames}
                       for t in sorted(self.tactile) if t in self.stats}
            failures = dict(self.failures)
        problems += [f"{device} failed: {why}" for device, why in failures.items()]
        contact = any(v["contact_frames"] > 0 for v in tactile.values())
        if tactile and not contact:
            warnings.append(f"no contact seen: the tactile frames never changed by the gate's midpoint "
                            f"m = {self.gate.m:g}")
        status = "error" if problems else "warning" if warnings else "ok"
        return {"status": status, "seconds": round(seconds, 3), "problems": problems, "warnings": warnings,
                "contact": contact if tactile else None, "tactile": tactile, "streams": streams,
                "gate": asdict(self.gate)}
