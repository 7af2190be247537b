"""Intel RealSense D435i colour stream through pyrealsense2 (extra `realsense`).

Roles: third_person and wrist; the serial number of a rig entry says which unit plays which. Frames are
recorded as `rgb8` sensor_msgs/Image on the role's topic, as realsense2_camera publishes them.

Time stamps. The driver turns on the colour sensor's `global_time_enabled` option, so librealsense reports
each frame's capture time in the *global time* domain: the camera's hardware clock translated to the host's
wall clock (milliseconds since the epoch), which is the clock `HostClock` stamps receive times with. A frame
in the `system_time` domain (host time at arrival, firmware without global time) is used as is, too. A frame
in the `hardware_clock` domain (the camera's own clock since power-on), and every frame of a playback file
(recorded in the past), is mapped to the host by the offset between receive and capture time of the first
frame it delivers, which keeps the camera's frame spacing.

Option `playback: PATH` reads a recording of the RealSense viewer or of librealsense's recorder (.bag or
.db3) through the same pipeline instead of a camera: a rig can be rehearsed without the hardware.
"""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path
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
)

EXTRA = "realsense"
ROLES = ("third_person", "wrist")


class RealSenseDriver:
    """One D435i's colour stream. Options: width, height, fps (640, 480, 30), timeout_ms (1000: one wait
    for a frame), stall_s (5: that long without a frame is a device failure), playback (a recording)."""

    def __init__(self, spec: DeviceSpec) -> None:
        if spec.role not in ROLES:
            raise DeviceError(f"RealSense ({spec.role})", f"role must be one of {', '.join(ROLES)}")
        self.role = spec.role
        self.serial = spec.serial
        playback = spec.option("playback", None)
        self.playback = Path(playback) if playback else None
        unit = self.serial or (f"playback {self.playback.name}" if self.playback else None)
        self.name = f"RealSense {unit} ({self.role})" if unit else f"RealSense ({self.role})"
        self.width = int(spec.positive(self.name, "width", 640))
        self.height = int(spec.positive(self.name, "height", 480))
        self.fps = int(spec.positive(self.name, "fps", 30))
        self.timeout_ms = int(spec.positive(self.name, "timeout_ms", 1000))
        self.stall_s = spec.positive(self.name, "stall_s", 5.0)
        self.streams = (StreamSpec(IMAGE_TOPICS[self.role], IMAGE, float(self.fps), image=True),)
        self._rs: Any = None
        self._pipe: Any = None
        self._player: Any = None

    def open(self) -> None:
        rs = import_or_fail("pyrealsense2", self.name, EXTRA)
        self._rs = rs
        ctx = rs.context()
        cfg = rs.config()
        if self.playback is not None:
            if not self.playback.is_file():
                raise DeviceError(self.name, f"playback file {self.playback} does not exist")
            cfg.enable_device_from_file(str(self.playback), repeat_playback=False)
        else:
            cfg.enable_device(self._pick_serial(rs, ctx))
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        pipe = rs.pipeline(ctx)
        try:
            if self.playback is None:
                device = cfg.resolve(rs.pipeline_wrapper(pipe)).get_device()
                _enable_global_time(rs, device)
            profile = pipe.start(cfg)
        except RuntimeError as err:
            raise DeviceError(self.name, f"cannot start the colour stream {self.width}x{self.height} rgb8 at "
                                         f"{self.fps} Hz ({err})") from err
        device = profile.get_device()
        if self.playback is not None:
            recorded = _info(rs, device, "serial_number")
            if self.serial is not None and recorded != self.serial:
                pipe.stop()
                raise DeviceError(self.name, f"serial {self.serial} is not in {self.playback} "
                                             f"(present: {recorded or 'none'})")
            self._player = device.as_playback()
        self._pipe = pipe

    def _pick_serial(self, rs: Any, ctx: Any) -> str:
        try:
            serials = [_info(rs, d, "serial_number") for d in ctx.query_devices()]
        except RuntimeError as err:
            raise DeviceError(self.name, f"cannot list RealSense devices ({err})") from err
        asked = f"serial {self.serial}" if self.serial else "any serial"
        if not serials:
            raise DeviceError(self.name, f"no RealSense device found (role {self.role}, {asked}): is the camera "
                                         "plugged into a USB 3 port?", extra=EXTRA)
        if self.serial is None:
            if len(serials) > 1:
                raise DeviceError(self.name, f"{len(serials)} RealSense devices present ({', '.join(serials)}): "
                                             f"give the serial of the {self.role} camera in the rig file")
            return serials[0]
        if self.serial not in serials:
            raise DeviceError(self.name, f"no RealSense device with serial {self.serial} (role {self.role}); "
                                         f"present: {', '.join(serials)}", extra=EXTRA)
        return self.serial

    def run(self, emit: Emit, stop: threading.Event, clock: Clock) -> None:
        if self._pipe is None:
            raise DeviceError(self.name, "run() before open()")
        rs = self._rs
        topic, frame_id = IMAGE_TOPICS[self.role], FRAME_IDS[self.role]
        host_domains = {rs.timestamp_domain.global_time, rs.timestamp_domain.system_time}
        offset_ns: int | None = None
        last_frame = time.monotonic()
        while not stop.is_set():
            try:
                ok, frames = self._pipe.try_wait_for_frames(self.timeout_ms)
            except RuntimeError as err:
                raise DeviceError(self.name, f"the camera failed while streaming ({err})") from err
            if not ok:
                if self._player is not None and self._player.current_status() == rs.playback_status.stopped:
                    stop.wait()  # the recording is over: nothing more comes this session
                    return
                # One missed wait is no failure (the monitor shows the stall); a long silence is.
                if time.monotonic() - last_frame > self.stall_s:
                    raise DeviceError(self.name, f"no colour frame for {self.stall_s:g} s")
                continue
            color = frames.get_color_frame()
            if not color:
                continue
            log_ns = clock.now_ns()
            last_frame = time.monotonic()
            stamp_ns = round(color.get_timestamp() * 1e6)
            if self._player is not None or color.get_frame_timestamp_domain() not in host_domains:
                if offset_ns is None:
                    offset_ns = log_ns - stamp_ns
                stamp_ns += offset_ns
            # get_data() is a view into librealsense's frame pool, which reuses the buffer: copy it.
            pixels = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)
            if pixels.shape != (self.height, self.width, 3):
                raise DeviceError(self.name, f"colour frame of shape {pixels.shape}, expected "
                                             f"({self.height}, {self.width}, 3)")
            emit(Record(topic, "image", log_ns, stamp_ns, int(color.get_frame_number()), frame_id, pixels,
                        "rgb8"))

    def close(self) -> None:
        if self._pipe is not None:
            with contextlib.suppress(RuntimeError):  # already stopped (a failed device): nothing to release
                self._pipe.stop()
            self._pipe = None
            self._player = None


def _info(rs: Any, device: Any, field: str) -> str:
    key = getattr(rs.camera_info, field)
    return str(device.get_info(key)) if device.supports(key) else ""


def _enable_global_time(rs: Any, device: Any) -> None:
    """Best effort: a sensor that refuses keeps its hardware clock, which run() maps to the host."""
    for sensor in device.query_sensors():
        with contextlib.suppress(RuntimeError):
            if sensor.supports(rs.option.global_time_enabled):
                sensor.set_option(rs.option.global_time_enabled, 1.0)


def make(spec: DeviceSpec) -> RealSenseDriver:
    return RealSenseDriver(spec)
