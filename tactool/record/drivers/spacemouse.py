"""3Dconnexion SpaceMouse through pyspacemouse (extra `spacemouse`), role spacemouse.

pyspacemouse reads the puck's raw HID reports through easyhid, which loads the system hidapi library
(`libhidapi-hidraw0` on Debian/Ubuntu) with cffi when it is first used. API as read from pyspacemouse 2.1.0
(api.py, device.py, types.py) and its 1.x README: `pyspacemouse.open()` returns the device (2.x raises
RuntimeError "No connected or supported devices found." when there is none, or "HID API is probably not
installed" without hidapi; 1.x returns None/False); `device.read()` (1.x: also the module's `read()`) returns
the state with t, x, y, z, roll, pitch, yaw in [-1, 1] (raw counts / 350) and `buttons`, a list of 0/1;
`device.close()` (1.x: the module's `close()`). pyspacemouse 2.x takes `axis_convention`: the driver asks for
AxisConvention.ROS (x forward, y left, z up, REP 103), the frame spacenav_node publishes in.

Recorded as spacenav_node does: a geometry_msgs/Twist on /spacenav/twist when the axes change and a
sensor_msgs/Joy (6 axes, 2 buttons) on /spacenav/joy when the axes or buttons change, both stamped with the
host time of the poll (Twist has no header, so only Joy carries it).
"""

from __future__ import annotations

import inspect
import threading
from typing import Any

import numpy as np

from tactool.messages.records import SPACENAV_HZ, TOPIC_JOY, TOPIC_TWIST, Record
from tactool.messages.ros import JOY, TWIST
from tactool.record.drivers.base import Clock, DeviceError, DeviceSpec, Emit, StreamSpec, import_or_fail, ticks

EXTRA = "spacemouse"
HIDAPI = "the system library hidapi (apt install libhidapi-hidraw0; brew install hidapi)"
AXES = ("x", "y", "z", "roll", "pitch", "yaw")
MAX_DRAIN = 64  # HID reports read per poll at most: one report per read(), several may be queued


class SpaceMouseDriver:
    """Options: rate (62.5 Hz polling), device (a pyspacemouse device name, e.g. "SpaceMouse Wireless"; None:
    the first one found), axis_convention ("ros"; pyspacemouse 2.x only)."""

    def __init__(self, spec: DeviceSpec) -> None:
        self.device_name = spec.option("device", None)
        self.name = f"SpaceMouse {self.device_name}" if self.device_name else "SpaceMouse"
        self.rate = spec.positive(self.name, "rate", SPACENAV_HZ)
        self.convention = str(spec.option("axis_convention", "ros"))
        self.streams = (StreamSpec(TOPIC_TWIST, TWIST, None), StreamSpec(TOPIC_JOY, JOY, None))
        self._pm: Any = None
        self._dev: Any = None

    def open(self) -> None:
        try:
            pm = import_or_fail("pyspacemouse", self.name, EXTRA)
        except OSError as err:  # a pyspacemouse that loads hidapi at import finds no library
            raise DeviceError(self.name, f"cannot load {HIDAPI} ({err})", extra=EXTRA) from err
        kwargs: dict[str, Any] = {}
        params = inspect.signature(pm.open).parameters
        if self.device_name:
            kwargs["device"] = self.device_name
        if "axis_convention" in params and hasattr(pm, "AxisConvention"):
            try:
                kwargs["axis_convention"] = pm.AxisConvention(self.convention)
            except ValueError as err:
                known = ", ".join(c.value for c in pm.AxisConvention)
                raise DeviceError(self.name, f"axis_convention must be one of {known}") from err
        try:
            dev = pm.open(**kwargs)
        except (RuntimeError, OSError, AttributeError, ValueError) as err:
            # pyspacemouse reports a missing hidapi as a RuntimeError (from easyhid's AttributeError).
            if "HID API" in str(err) or isinstance(err, (OSError, AttributeError)):
                raise DeviceError(self.name, f"pyspacemouse needs {HIDAPI} ({err})", extra=EXTRA) from err
            raise DeviceError(self.name, f"no SpaceMouse found ({err})", extra=EXTRA) from err
        if not dev:
            raise DeviceError(self.name, "no SpaceMouse found", extra=EXTRA)
        self._pm, self._dev = pm, dev

    def _read(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(device time, axes (6,), buttons (2,) int32), drained to the newest queued report. Values are
        copied at once: pyspacemouse 2.x returns the same mutable state object on every read."""
        reader = self._dev.read if hasattr(self._dev, "read") else self._pm.read
        t_prev: float | None = None
        for _ in range(MAX_DRAIN):
            state = reader()
            t = float(state.t)
            if t == t_prev:
                break
            t_prev = t
        axes = np.array([float(getattr(state, a)) for a in AXES], dtype=np.float64)
        pressed = list(state.buttons)[:2]
        buttons = np.array(pressed + [0] * (2 - len(pressed)), dtype=np.int32)
        return t_prev if t_prev is not None else -1.0, axes, buttons

    def run(self, emit: Emit, stop: threading.Event, clock: Clock) -> None:
        if self._dev is None:
            raise DeviceError(self.name, "run() before open()")
        last_axes: np.ndarray | None = None
        last_buttons: np.ndarray | None = None
        n_twist = n_joy = 0
        for _ in ticks(self.rate, stop):
            try:
                _, axes, buttons = self._read()
            except Exception as err:  # easyhid raises HIDException / OSError when the puck is unplugged
                raise DeviceError(self.name, f"reading the SpaceMouse failed ({err})") from err
            now = clock.now_ns()
            axes_changed = last_axes is None or not np.array_equal(axes, last_axes)
            if axes_changed:
                emit(Record(TOPIC_TWIST, "twist", now, now, n_twist, "", axes.copy()))
                n_twist += 1
            if axes_changed or last_buttons is None or not np.array_equal(buttons, last_buttons):
                emit(Record(TOPIC_JOY, "joy", now, now, n_joy, "", (axes.copy(), buttons.copy())))
                n_joy += 1
            last_axes, last_buttons = axes, buttons

    def close(self) -> None:
        if self._dev is not None:
            closer = self._dev.close if hasattr(self._dev, "close") else self._pm.close
            try:
                closer()
            finally:
                self._dev = None


def make(spec: DeviceSpec) -> SpaceMouseDriver:
    return SpaceMouseDriver(spec)
