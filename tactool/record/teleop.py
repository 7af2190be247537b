"""SpaceMouse teleoperation of the robot while recording, for rigs where the recorder drives the arm.

Enabled by the rig file's `teleop:` mapping (docs/RECORD.md). The puck's deflection (-1..1 per axis, as
spacenav_node and the SpaceMouse driver give it) is scaled to an end-effector twist, full deflection being
`v_max` m/s and `w_max` rad/s, the synthetic rig's scaling; button 0 closes the gripper to `close_width`,
button 1 opens it to `open_width`. Commands go out at `rate` Hz from a thread of their own, so a slow robot
link never holds up recording; a puck that has sent nothing for `stale_s` commands zero velocity. A command
that fails stops the teleop (and is reported): the arm is never left moving on an old command.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.messages.records import TOPIC_JOY, TOPIC_TWIST, V_MAX, W_MAX, Record
from tactool.record.drivers.base import ticks
from tactool.record.drivers.robot import Robot

SETTINGS = ("v_max", "w_max", "rate", "open_width", "close_width", "stale_s")  # the rig file's teleop: keys


class Teleop:
    def __init__(self, robot: Robot, warn: Callable[[str], None], v_max: float = V_MAX, w_max: float = W_MAX,
                 rate: float = 30.0, open_width: float = 0.08, close_width: float = 0.0, stale_s: float = 0.5) -> None:
        self.robot, self.warn = robot, warn
        self.scale = np.array([v_max] * 3 + [w_max] * 3)
        self.rate = rate
        self.widths = (close_width, open_width)
        self.stale_s = stale_s
        self._axes: npt.NDArray[np.float64] = np.zeros(6)
        self._seen = 0.0  # monotonic time of the puck's last message
        self._gripper: float | None = None
        self._buttons = (0, 0)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.failed: str | None = None

    @classmethod
    def from_settings(cls, robot: Robot, settings: dict[str, Any], warn: Callable[[str], None]) -> Teleop:
        return cls(robot, warn, **{k: float(settings[k]) for k in SETTINGS if k in settings})

    def observe(self, rec: Record) -> None:
        """A SpaceMouse message (other topics are ignored)."""
        if rec.topic not in (TOPIC_TWIST, TOPIC_JOY):
            return
        axes = np.asarray(rec.data if rec.topic == TOPIC_TWIST else rec.data[0], dtype=np.float64)
        with self._lock:
            self._axes = np.clip(axes[:6], -1.0, 1.0)
            self._seen = time.monotonic()
            if rec.topic == TOPIC_JOY:
                b = [int(x) for x in rec.data[1][:2]] + [0, 0]
                pressed = (b[0], b[1])
                for i in (0, 1):
                    if pressed[i] and not self._buttons[i]:
                        self._gripper = self.widths[i]
                self._buttons = pressed

    def command(self) -> tuple[npt.NDArray[np.float64], float | None]:
        """The twist and gripper width to send now (the gripper only once per press)."""
        with self._lock:
            fresh = time.monotonic() - self._seen <= self.stale_s
            twist = self._axes * self.scale if fresh else np.zeros(6)
            gripper, self._gripper = self._gripper, None
        return twist, gripper

    def start(self, stop: threading.Event) -> None:
        self._thread = threading.Thread(target=self._loop, args=(stop,), name="record-teleop", daemon=True)
        self._thread.start()

    def _loop(self, stop: threading.Event) -> None:
        for _ in ticks(self.rate, stop):
            twist, gripper = self.command()
            try:
                self.robot.command(twist, gripper)
                self.sent += 1
            except Exception as err:  # any failure of the link: stop commanding, say why
                self.failed = f"{self.robot.address}: {err}"
                self.warn(f"teleop stopped: the robot refused a command ({self.failed})")
                return
        try:
            self.robot.command(np.zeros(6), None)  # the session ends: leave the arm at rest
        except Exception as err:  # the link may already be gone; the arm's own watchdog stops it then
            self.warn(f"teleop: the final stop command failed ({self.robot.address}: {err})")

    def join(self, timeout: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout)
