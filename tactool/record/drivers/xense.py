"""Xense fingertip tactile sensors through xensesdk (extra `xense`), roles tactile_left / tactile_right.

The xensesdk API used here, as read from xensesdk 2.2.2 (its modules are compiled; signatures from
`inspect.signature` on the installed package, behaviour from its documentation
docs/source/XenseSDK/usr/API/*.rst):
- `Sensor.scanSerialNumber()` (static) returns a dict keyed by the serial numbers of the connected
  sensors (`{}` when there is none);
- `Sensor.create(cam_id, config_path=None, *, ..., check_serial=True)` opens one sensor by serial number
  (a str) and raises ValueError("Bad serial number: ...") for one that is not connected;
- `sensor.selectSensorInfo(*output_types)` returns one value per requested `Sensor.OutputType`, all from the
  same frame, None where a value is not available: `OutputType.Rectify` is the rectified image, a
  (700, 400, 3) uint8 array in BGR order (OpenCV's), `OutputType.TimeStamp` the sensor's time stamp in s;
- `sensor.release()` frees the camera.
The image is recorded as it comes, `bgr8`, as the synthetic rig and the Xense ROS driver publish it.

The SDK hands out the latest frame whenever asked, so the driver polls (option rate, default 30 Hz) and
skips a poll that returns the frame it already has (same sensor time stamp). Header stamps are the sensor's
time stamps mapped to the host by the offset at the first frame it delivers (the SDK does not say which
clock they count from), or the receive time where the SDK gives no time stamp.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from tactool.messages.records import Record
from tactool.messages.ros import IMAGE
from tactool.record.drivers.base import (
    FRAME_IDS,
    IMAGE_TOPICS,
    Clock,
    DeviceError,
    DeviceSpec,
    Emit,
    StreamSpec,
    import_or_fail,
    ticks,
)

EXTRA = "xense"
ROLES = ("tactile_left", "tactile_right")


class XenseDriver:
    """One Xense sensor's rectified image. Options: rate (30 Hz polling), config_path (the sensor's
    calibration file or folder, passed to Sensor.create)."""

    def __init__(self, spec: DeviceSpec) -> None:
        if spec.role not in ROLES:
            raise DeviceError(f"Xense ({spec.role})", f"role must be one of {', '.join(ROLES)}")
        self.role = spec.role
        self.serial = spec.serial
        self.name = f"Xense {self.serial} ({self.role})" if self.serial else f"Xense ({self.role})"
        self.rate = spec.positive(self.name, "rate", 30.0)
        self.config_path = spec.option("config_path", None)
        self.streams = (StreamSpec(IMAGE_TOPICS[self.role], IMAGE, self.rate, image=True),)
        self._sdk: Any = None
        self._sensor: Any = None

    def open(self) -> None:
        sdk = import_or_fail("xensesdk", self.name, EXTRA)
        sensor_cls = sdk.Sensor
        try:
            present = sorted(str(s) for s in (sensor_cls.scanSerialNumber() or {}))
        except Exception as err:  # the SDK's own errors are plain exceptions of many kinds
            raise DeviceError(self.name, f"cannot list Xense sensors ({err})") from err
        asked = f"serial {self.serial}" if self.serial else "any serial"
        if not present:
            raise DeviceError(self.name, f"no Xense sensor found (role {self.role}, {asked})", extra=EXTRA)
        serial = self.serial
        if serial is None:
            if len(present) > 1:
                raise DeviceError(self.name, f"{len(present)} Xense sensors present ({', '.join(present)}): give "
                                             f"the serial of the {self.role} sensor in the rig file")
            serial = present[0]
        elif serial not in present:
            raise DeviceError(self.name, f"no Xense sensor with serial {serial} (role {self.role}); present: "
                                         f"{', '.join(present)}", extra=EXTRA)
        kwargs = {"config_path": self.config_path} if self.config_path else {}
        try:
            self._sensor = sensor_cls.create(serial, **kwargs)
        except Exception as err:
            raise DeviceError(self.name, f"cannot open the sensor ({err})") from err
        self.serial = serial
        self._sdk = sensor_cls

    def run(self, emit: Emit, stop: threading.Event, clock: Clock) -> None:
        if self._sensor is None:
            raise DeviceError(self.name, "run() before open()")
        out = self._sdk.OutputType
        topic, frame_id = IMAGE_TOPICS[self.role], FRAME_IDS[self.role]
        seq = 0
        offset_ns: int | None = None
        last_stamp: float | None = None
        for _ in ticks(self.rate, stop):
            try:
                image, stamp = self._sensor.selectSensorInfo(out.Rectify, out.TimeStamp)
            except Exception as err:
                raise DeviceError(self.name, f"reading the sensor failed ({err})") from err
            if image is None:
                continue  # no frame yet: the monitor reports a stall if it lasts
            log_ns = clock.now_ns()
            t = None if stamp is None else float(np.asarray(stamp, dtype=np.float64).reshape(-1)[0])
            if t is not None and t == last_stamp:
                continue  # the frame of the previous poll
            last_stamp = t
            if t is None:
                header_ns = log_ns
            else:
                if offset_ns is None:
                    offset_ns = log_ns - round(t * 1e9)
                header_ns = round(t * 1e9) + offset_ns
            pixels = np.array(image, dtype=np.uint8, copy=True)  # the SDK may reuse its buffer
            if pixels.ndim != 3 or pixels.shape[2] != 3:
                raise DeviceError(self.name, f"rectified image of shape {pixels.shape}, expected (H, W, 3)")
            emit(Record(topic, "image", log_ns, header_ns, seq, frame_id, pixels, "bgr8"))
            seq += 1

    def close(self) -> None:
        if self._sensor is not None:
            try:
                self._sensor.release()
            finally:
                self._sensor = None


def make(spec: DeviceSpec) -> XenseDriver:
    return XenseDriver(spec)
