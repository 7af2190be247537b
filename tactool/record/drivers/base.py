"""The seam between a device and the recorder.

A driver owns one device (a camera, a fingertip, the SpaceMouse, the robot). The recorder calls `open()`
once before the first episode, then runs `run(emit, stop)` in a thread of its own for each episode: the driver
reads its device until `stop` is set and hands every message to `emit` as a `Record` (tactool.synth.stream):
`header_ns` is the device's own timestamp, `log_ns` the host receive time from the recorder's clock
(`clock.now_ns()`), `seq` the device's frame counter where it has one (a gap is a dropped frame). `close()`
releases the device after the last episode. The recorder serialises records into ROS2 messages of the
topics that `streams` declares, so every driver writes what `tactool convert` reads without a mapping file.

A driver whose library is missing, or that finds no device, raises `DeviceError` from `open()`, naming the
device and the pip extra to install.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from tactool.errors import TactoolError
from tactool.messages.records import Record

Emit = Callable[[Record], None]


class DeviceError(TactoolError):
    """A device cannot be used: library missing, no such device, or the device failed."""

    def __init__(self, device: str, reason: str, *, extra: str | None = None) -> None:
        self.device = device
        hint = f" (pip install 'tactool[{extra}]')" if extra else ""
        super().__init__(f"{device}: {reason}{hint}")


@dataclass(frozen=True)
class StreamSpec:
    """One topic a driver publishes. `rate_hz` None: sent on change only (no rate or stall check)."""

    topic: str
    msgtype: str  # ROS2 style, e.g. "sensor_msgs/msg/Image"
    rate_hz: float | None
    image: bool = False  # a camera or tactile image (frames are checked for drops)


class Clock(Protocol):
    """The host clock the recorder stamps receive times with; the simulated rig may replace it."""

    def now_ns(self) -> int: ...


class HostClock:
    """Wall-clock nanoseconds (time.time_ns): comparable with the ROS time stamps of other recorders."""

    def now_ns(self) -> int:
        return time.time_ns()


class Driver(Protocol):
    name: str  # shown to the operator and in errors, e.g. "RealSense 123456 (third_person)"
    streams: tuple[StreamSpec, ...]

    def open(self) -> None: ...

    def run(self, emit: Emit, stop: threading.Event, clock: Clock) -> None:
        """Read the device until `stop` is set, handing each message to `emit`. Raise DeviceError when the
        device fails (the recorder reports it as that stream's failure)."""
        ...

    def close(self) -> None: ...


def import_or_fail(module: str, device: str, extra: str) -> Any:
    """`import module`, or DeviceError naming the device and the extra that installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        raise DeviceError(device, f"the Python package {module!r} is not installed ({err})", extra=extra) from err
    except (ImportError, OSError) as err:  # the package is there but a system library it loads is not
        raise DeviceError(device, f"the Python package {module!r} is installed but cannot load a system library "
                          f"({err}); install that library with the system's package manager") from err


def ticks(rate_hz: float, stop: threading.Event) -> Iterator[None]:
    """Once per 1/rate_hz on a fixed grid until `stop` is set; after a stall the grid moves on rather than
    catching up in a burst."""
    period = 1.0 / rate_hz
    due = time.monotonic()
    while not stop.wait(max(0.0, due - time.monotonic())):
        due = max(due + period, time.monotonic() - period)
        yield


@dataclass(frozen=True)
class DeviceSpec:
    """One device of a rig file (`devices:` entry): which driver, which role it plays, which unit."""

    driver: str  # "realsense" | "xense" | "spacemouse" | "franka-bridge" | "franky" | "panda-py" | "sim"
    role: str  # "third_person" | "wrist" | "tactile_left" | "tactile_right" | "spacemouse" | "robot"
    serial: str | None = None  # the unit's serial number (cameras, fingertips); None: the only one present
    options: dict[str, Any] | None = None  # driver-specific settings (resolution, address, ...)

    def option(self, key: str, default: Any) -> Any:
        return (self.options or {}).get(key, default)

    def positive(self, device: str, key: str, default: float) -> float:
        """A numeric option, > 0; DeviceError naming the device and the option otherwise."""
        value = self.option(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise DeviceError(device, f"option {key} must be a positive number, not {value!r}")
        return float(value)


ROLES = ("third_person", "wrist", "tactile_left", "tactile_right", "spacemouse", "robot")
# The topics each role is recorded on: those of the synthetic rig (tactool.synth), which role detection
# maps without a mapping file.
IMAGE_TOPICS = {"third_person": "/camera_third/color/image_raw", "wrist": "/camera_wrist/color/image_raw",
                "tactile_left": "/xense/left/rectify", "tactile_right": "/xense/right/rectify"}
FRAME_IDS = {"third_person": "camera_third_color_optical_frame", "wrist": "camera_wrist_color_optical_frame",
             "tactile_left": "xense_left", "tactile_right": "xense_right"}
