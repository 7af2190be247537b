"""The simulated rig: the synthetic generator's devices (tactool.synth) behind the driver interface.

Each simulated device replays its own stream of synthetic episode k when the recorder begins episode k.
Paced (the default), a message is emitted when its time comes on the host clock, stamped with the host
receive time, and its device stamp is moved onto the host clock with the device's own offset kept: the
recorder sees what a real rig would give it. Unpaced (`paced=False`, for tests), messages go out as fast as
they render with their synthetic times and stamps unchanged, so a recording holds exactly the messages of
`tactool synth`'s log of the same episode. A stall (`stalls`) withholds a device's messages for a while, as
a camera that stops delivering frames.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from tactool.messages.records import (
    SPACENAV_HZ,
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOINTS,
    TOPIC_JOY,
    TOPIC_TAC_L,
    TOPIC_TAC_R,
    TOPIC_THIRD,
    TOPIC_TWIST,
    TOPIC_WRIST,
    Record,
)
from tactool.messages.ros import topic_types
from tactool.record.drivers.base import Clock, Emit, StreamSpec
from tactool.synth import SynthConfig
from tactool.synth.stream import device_streams
from tactool.synth.trajectory import build_script

SIM_ROLES = ("third_person", "wrist", "tactile_left", "tactile_right", "robot", "spacemouse")
# role -> (topics with their rate; None: on change), the synthetic streams it replays
_STREAMS: dict[str, tuple[tuple[tuple[str, float | None], ...], tuple[str, ...]]] = {
    "third_person": (((TOPIC_THIRD, 30.0),), ("third_person",)),
    "wrist": (((TOPIC_WRIST, 30.0),), ("wrist",)),
    "tactile_left": (((TOPIC_TAC_L, 30.0),), ("tactile_left",)),
    "tactile_right": (((TOPIC_TAC_R, 30.0),), ("tactile_right",)),
    "robot": (((TOPIC_FRANKA, 50.0), (TOPIC_JOINTS, 50.0), (TOPIC_GRIPPER, 30.0)), ("robot", "gripper")),
    "spacemouse": (((TOPIC_TWIST, None), (TOPIC_JOY, None)), ("spacemouse",)),
}
_ = SPACENAV_HZ  # the puck's event rate; its topics are on change, so no rate is checked


@dataclass
class _Episode:
    index: int
    start_ns: int  # the synthetic episode's start (its log times count from here)
    t0_ns: int  # the host time it begins at (paced) or start_ns (unpaced)
    task: str
    streams: dict[str, Iterator[Record]]
    started: bool = False
    done: set[str] = field(default_factory=set)


class SimClock:
    """Host time when paced; unpaced, the synthetic start of the episode in progress (the recorder stamps
    the task message and the episode's start with it)."""

    def __init__(self, rig: SimRig) -> None:
        self._rig = rig

    def now_ns(self) -> int:
        if self._rig.paced:
            return time.time_ns()
        ep = self._rig.current
        return ep.start_ns if ep is not None else 0


class SimRig:
    """Simulated devices for `roles`, replaying the episodes of `cfg` (its format is ignored)."""

    def __init__(self, cfg: SynthConfig, roles: tuple[str, ...] = SIM_ROLES, paced: bool = True,
                 stalls: dict[str, tuple[float, float]] | None = None) -> None:
        cfg.validate()
        if other := cfg.rig_options():  # its devices are the standard rig's; replaying another would mislabel it
            opts = ", ".join(f"{k}={v!r}" for k, v in other.items())
            raise ValueError(f"the simulated rig is the standard rig; {opts} is not simulated here")
        unknown = [r for r in roles if r not in _STREAMS]
        if unknown:
            raise ValueError(f"no simulated device for role {unknown[0]!r} (simulated: {', '.join(SIM_ROLES)})")
        self.cfg = cfg
        self.roles = roles
        self.paced = paced
        self.stalls = dict(stalls or {})  # role -> (from s, for s) after the episode start
        self.clock: Clock = SimClock(self)
        self.current: _Episode | None = None
        self._cond = threading.Condition()
        self.drivers = [SimDriver(self, role) for role in roles]

    def begin_episode(self, index: int) -> None:
        """Prepare synthetic episode `index`; the devices replay it from `go()` on."""
        script = build_script(dataclasses.replace(self.cfg, episodes=max(self.cfg.episodes, index + 1)), index)
        streams = {k: _primed(v) for k, v in
                   device_streams(script, self.cfg.scale, self.cfg.compressed, self.cfg.drop_rate).items()}
        t0 = time.time_ns() if self.paced else script.start_ns
        with self._cond:
            self.current = _Episode(index, script.start_ns, t0, script.spec.text, streams)

    def go(self) -> None:
        with self._cond:
            if self.current is not None:
                if self.paced:
                    self.current.t0_ns = time.time_ns()
                self.current.started = True
            self._cond.notify_all()

    def default_task(self) -> str | None:
        return self.current.task if self.current is not None else None

    def finished(self) -> bool:
        """Every device has replayed the whole of the episode in progress."""
        ep = self.current
        return ep is not None and ep.done >= set(self.roles)

    def _next(self, role: str, after: int, stop: threading.Event) -> _Episode | None:
        with self._cond:
            while not stop.is_set():
                ep = self.current
                if ep is not None and ep.index > after and ep.started:
                    return ep
                self._cond.wait(0.05)
        return None

    def _done(self, ep: _Episode, role: str) -> None:
        with self._cond:
            ep.done.add(role)
            ep.streams = {k: v for k, v in ep.streams.items() if k not in _STREAMS[role][1]}


def _primed(stream: Iterator[Record]) -> Iterator[Record]:
    """The stream with its first message made now: a generator's set-up (the robot's whole trajectory, the
    first frames) then happens before the episode starts rather than as a stall at its beginning."""
    import itertools

    first = next(stream, None)
    return stream if first is None else itertools.chain([first], stream)


class SimDriver:
    """One simulated device of a SimRig."""

    def __init__(self, rig: SimRig, role: str) -> None:
        self.rig = rig
        self.role = role
        self.name = f"simulated {role}"
        msgtypes = topic_types(rig.cfg.compressed)
        specs = []
        for topic, rate in _STREAMS[role][0]:
            name = topic + ("/compressed" if rig.cfg.compressed and role in ("third_person", "wrist") else "")
            specs.append(StreamSpec(name, msgtypes[name], rate, image=rate is not None and "image" in
                                    msgtypes[name].lower()))
        self.streams = tuple(specs)

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def run(self, emit: Emit, stop: threading.Event, clock: Clock) -> None:
        import heapq

        last = -1
        while (ep := self.rig._next(self.role, last, stop)) is not None:
            last = ep.index
            parts = [ep.streams[k] for k in _STREAMS[self.role][1]]
            stall = self.rig.stalls.get(self.role)
            for rec in heapq.merge(*parts, key=lambda r: r.log_ns):
                if stop.is_set() or (self.rig.current is not None and self.rig.current.index != ep.index):
                    break
                offset = rec.log_ns - ep.start_ns
                if stall is not None and stall[0] <= offset / 1e9 < stall[0] + stall[1]:
                    continue  # the device delivers nothing while stalled
                if not self.rig.paced:
                    emit(rec)
                    continue
                wait = (ep.t0_ns + offset - time.time_ns()) / 1e9
                if wait > 0 and stop.wait(wait):
                    break
                emit(dataclasses.replace(rec, log_ns=clock.now_ns(), header_ns=rec.header_ns - ep.start_ns + ep.t0_ns))
            self.rig._done(ep, self.role)
