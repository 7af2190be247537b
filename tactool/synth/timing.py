"""When each sensor's messages happen: capture time, the device's own header stamp, and the host log time.

A device samples on its own clock at a nominal rate with jitter, starts within ~100 ms of the episode start,
stamps headers in its own clock (a constant offset of a few ms from the host), and its messages reach the
recorder after a transport latency of a few ms; some camera and tactile frames are lost on the way.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DeviceClock:
    rate_hz: float
    jitter_s: float  # std of the capture time around the nominal grid
    offset_ms: tuple[float, float]  # range of the device clock's constant offset from the host clock
    latency_ms: tuple[float, float]  # range of the base transport latency
    latency_tail_ms: float  # mean of the exponential extra latency of each message
    droppable: bool  # frames of this device can be lost


# The rig: two RealSense D435i, two Xense fingertips, libfranka's state publisher, the gripper driver.
CAMERA = DeviceClock(30.0, 1.5e-3, (-6.0, 6.0), (8.0, 14.0), 1.5, True)
TACTILE = DeviceClock(30.0, 1.2e-3, (-4.0, 4.0), (3.0, 6.0), 1.0, True)
ROBOT = DeviceClock(50.0, 0.2e-3, (0.0, 0.0), (0.5, 1.5), 0.3, False)  # stamped by the host's realtime clock
GRIPPER = DeviceClock(30.0, 0.8e-3, (0.0, 0.0), (0.8, 2.0), 0.4, False)
# Other rigs' devices (their rates are set per config with `at`).
TAXEL = DeviceClock(30.0, 0.5e-3, (0.0, 0.0), (1.0, 3.0), 0.5, False)  # a magnetometer skin over USB serial
FT = DeviceClock(500.0, 0.02e-3, (-1.0, 1.0), (0.3, 0.8), 0.1, False)  # a wrist F/T sensor's own clock
TARGET = DeviceClock(50.0, 0.5e-3, (0.0, 0.0), (0.2, 0.6), 0.2, False)  # the teleop node's commands, on the host


def at(clock: DeviceClock, rate_hz: float) -> DeviceClock:
    """`clock` sampling at another rate."""
    return clock if rate_hz == clock.rate_hz else dataclasses.replace(clock, rate_hz=float(rate_hz))


@dataclass(frozen=True)
class StreamTimes:
    capture_s: F64  # true capture time relative to the episode start (what the renderers sample)
    header_ns: I64  # stamp in the device clock
    log_ns: I64  # host receive time, strictly increasing


def stream_times(clock: DeviceClock, seconds: float, start_ns: int, drop_rate: float,
                 rng: np.random.Generator) -> StreamTimes:
    first = rng.uniform(0.0, 0.1)
    n = int(np.floor((seconds - first) * clock.rate_hz)) + 1
    period = 1.0 / clock.rate_hz
    capture = first + np.arange(n) * period + rng.normal(0.0, clock.jitter_s, n)
    capture = np.clip(capture, 0.0, seconds)
    latency = rng.uniform(*clock.latency_ms) * 1e-3 + rng.exponential(clock.latency_tail_ms * 1e-3, n)
    keep: npt.NDArray[np.bool_] = np.ones(n, dtype=bool)
    if clock.droppable and drop_rate > 0:
        keep = rng.random(n) >= drop_rate
        keep[0] = True  # a stream always shows up
    offset_ns = int(rng.uniform(*clock.offset_ms) * 1e6)
    capture = capture[keep]
    header = start_ns + np.round(capture * 1e9).astype(np.int64) + offset_ns
    # One transport link delivers in order: a late message delays the ones behind it.
    log = _in_order(start_ns + np.round((capture + latency[keep]) * 1e9).astype(np.int64))
    return StreamTimes(capture_s=capture, header_ns=header, log_ns=log)


def on_change_times(values: F64, poll_s: F64, start_ns: int, latency_ms: float,
                    rng: np.random.Generator) -> tuple[npt.NDArray[np.intp], I64]:
    """Indices of the polls whose value differs from the last published one, and their log times: the
    spacenav driver publishes only on change."""
    changed = np.ones(len(values), dtype=bool)
    changed[1:] = np.any(values[1:] != values[:-1], axis=1)
    idx = np.flatnonzero(changed)
    lat = latency_ms * 1e-3 + rng.exponential(0.3e-3, len(idx))
    return idx, _in_order(start_ns + np.round((poll_s[idx] + lat) * 1e9).astype(np.int64))


def _in_order(log: I64) -> I64:
    """out[i] = max(log[i], out[i-1] + 1): strictly increasing receive times."""
    ar = np.arange(len(log), dtype=np.int64)
    return np.maximum.accumulate(log - ar) + ar
