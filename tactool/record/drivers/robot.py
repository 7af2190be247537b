"""The Franka's state and commands behind one small `Robot` interface, and the driver that records it.

Three robots: `BridgeRobot`, a Franka behind a network bridge that speaks JSON over HTTP (stdlib only) or
ZMQ REQ/REP (pyzmq, extra `franka-bridge`), the protocol in docs/RECORD.md, "Real devices"; `FrankyRobot`
(franky-control, extra `franky`) and `PandaPyRobot` (panda-python, extra `panda-py`), which talk to the
robot's FCI through libfranka themselves. `RobotDriver` polls `state()` and records franka_msgs/FrankaState,
the arm's JointState and the gripper's JointState, the three topics franka_ros publishes.

Header stamps: the robot's own time (libfranka's `time`, seconds since the controller booted) is mapped to
the host by the offset between receive time and robot time of the first state it reads, so header
stamps keep the controller's 1 kHz clock spacing and never jump with network jitter; the offset is taken
afresh when the robot's clock goes backwards (a controller reboot).
"""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from tactool.messages.records import (
    ARM_JOINTS,
    FINGER_JOINTS,
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOINTS,
    FrankaSample,
    Joints,
    Record,
)
from tactool.messages.ros import FRANKA, JOINT_STATE
from tactool.record.drivers.base import Clock, DeviceError, DeviceSpec, Emit, StreamSpec, import_or_fail, ticks

F64 = npt.NDArray[np.float64]
# The bridge is on the robot's network: never through a proxy from the environment (http_proxy).
_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))

# Bridge JSON field -> (RobotState field, length); gripper_width and time are numbers.
BRIDGE_FIELDS = {"q": ("q", 7), "dq": ("dq", 7), "O_T_EE": ("o_t_ee", 16), "O_dP_EE": ("o_dp_ee", 6),
                 "tau_J": ("tau_j", 7), "O_F_ext_hat_K": ("o_f_ext", 6)}


@dataclass(frozen=True)
class RobotState:
    """One state of the arm, in libfranka's units and frames."""

    q: F64  # (7,) joint positions [rad]
    dq: F64  # (7,) joint velocities [rad/s]
    o_t_ee: F64  # (16,) end-effector pose in the base frame, column-major 4x4 as libfranka
    o_dp_ee: F64  # (6,) end-effector twist in the base frame [m/s, rad/s]
    tau_j: F64  # (7,) measured joint torques [Nm]
    o_f_ext: F64  # (6,) estimated external wrench in the base frame [N, Nm]
    gripper_width: float  # [m]
    time_s: float  # robot time [s]


class Robot(Protocol):
    address: str  # shown in errors: a URL, a ZMQ endpoint or the FCI host

    def connect(self) -> None: ...

    def state(self) -> RobotState: ...

    def command(self, twist: F64, gripper: float | None) -> None:
        """Move the end effector at `twist` (6,) [m/s, rad/s] in the base frame; move the gripper to
        `gripper` [m] unless None."""
        ...

    def close(self) -> None: ...


def _vector(device: str, source: str, key: str, value: Any, n: int) -> F64:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise DeviceError(device, f"{source}: field {key!r} is not a list of numbers ({err})") from err
    if arr.shape != (n,):
        raise DeviceError(device, f"{source}: field {key!r} has {arr.size} values, expected {n}")
    return arr


def state_from_json(device: str, source: str, doc: Any) -> RobotState:
    """A bridge's state reply -> RobotState; DeviceError naming the source and the missing or bad field."""
    if not isinstance(doc, dict):
        raise DeviceError(device, f"{source}: the reply is not a JSON object")
    missing = [k for k in (*BRIDGE_FIELDS, "gripper_width", "time") if k not in doc]
    if missing:
        raise DeviceError(device, f"{source}: the reply misses field(s) {', '.join(missing)}")
    vec = {name: _vector(device, source, key, doc[key], n) for key, (name, n) in BRIDGE_FIELDS.items()}
    try:
        width, t = float(doc["gripper_width"]), float(doc["time"])
    except (TypeError, ValueError) as err:
        raise DeviceError(device, f"{source}: gripper_width and time must be numbers ({err})") from err
    return RobotState(**vec, gripper_width=width, time_s=t)


class BridgeRobot:
    """A Franka behind a bridge process on the robot's PC. HTTP: GET {url}/state, POST {url}/command.
    ZMQ: one REQ socket, {"op": "state"} / {"op": "command", ...}. Every request waits `timeout_s`."""

    def __init__(self, *, url: str | None = None, zmq: str | None = None, timeout_s: float = 1.0) -> None:
        if (url is None) == (zmq is None):
            raise DeviceError("Franka bridge", "give exactly one of the options url (http://host:port) and "
                                               "zmq (tcp://host:port)")
        self.url = url.rstrip("/") if url else None
        self.address = self.url or str(zmq)
        self.timeout_s = timeout_s
        self.name = f"Franka bridge {self.address}"
        self._zmq_mod: Any = None
        self._ctx: Any = None
        self._sock: Any = None
        self._lock = threading.Lock()  # a REQ socket takes one request at a time, from any thread

    def connect(self) -> None:
        if self.url is None:
            self._zmq_mod = import_or_fail("zmq", self.name, "franka-bridge")
            self._ctx = self._zmq_mod.Context()
            self._open_socket()
        self.state()  # fail here, at open(), when nothing answers

    def _open_socket(self) -> None:
        zmq = self._zmq_mod
        sock = self._ctx.socket(zmq.REQ)
        ms = max(1, round(self.timeout_s * 1000))
        for opt, val in ((zmq.RCVTIMEO, ms), (zmq.SNDTIMEO, ms), (zmq.LINGER, 0)):
            sock.setsockopt(opt, val)
        sock.connect(self.address)
        self._sock = sock

    def _http(self, path: str, body: dict[str, Any] | None = None) -> Any:
        target = f"{self.url}{path}"
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(target, data=data, method="GET" if body is None else "POST",
                                     headers={"Content-Type": "application/json"} if body else {})
        try:
            with _OPENER.open(req, timeout=self.timeout_s) as resp:
                raw = resp.read()
        except urllib.error.HTTPError as err:
            detail = err.read(300).decode(errors="replace").strip()
            raise DeviceError(self.name, f"{target} answered HTTP {err.code} {detail}".strip()) from err
        except (urllib.error.URLError, OSError) as err:  # refused, unreachable, timed out
            reason = getattr(err, "reason", err)
            raise DeviceError(self.name, f"no answer from {target} within {self.timeout_s:g} s ({reason})") from err
        if not raw.strip():
            return None
        try:
            return json.loads(raw)
        except ValueError as err:
            raise DeviceError(self.name, f"{target} did not answer JSON ({err})") from err

    def _zmq(self, request: dict[str, Any]) -> Any:
        zmq = self._zmq_mod
        if self._sock is None:
            raise DeviceError(self.name, "not connected")
        with self._lock:
            try:
                self._sock.send_json(request)
                return self._sock.recv_json()
            except zmq.Again as err:
                # A REQ socket that missed its reply cannot send again: start a fresh one for the next try.
                self._sock.close(linger=0)
                self._open_socket()
                raise DeviceError(self.name, f"no answer from {self.address} within {self.timeout_s:g} s "
                                             f"to {request['op']!r}") from err
            except (zmq.ZMQError, ValueError) as err:
                raise DeviceError(self.name, f"{self.address}: {request['op']!r} failed ({err})") from err

    def state(self) -> RobotState:
        if self.url is not None:
            return state_from_json(self.name, f"{self.url}/state", self._http("/state"))
        return state_from_json(self.name, f"{self.address} state", self._zmq({"op": "state"}))

    def command(self, twist: F64, gripper: float | None) -> None:
        body = {"twist": [float(v) for v in _vector(self.name, "command", "twist", twist, 6)],
                "gripper": None if gripper is None else float(gripper)}
        reply = self._http("/command", body) if self.url is not None else self._zmq({"op": "command", **body})
        if isinstance(reply, dict) and reply.get("error"):
            raise DeviceError(self.name, f"the bridge refused the command: {reply['error']}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None
        if self._ctx is not None:
            self._ctx.term()
            self._ctx = None


class _GripperWidth:
    """The gripper's width, read in a thread of its own: libfranka's gripper read blocks until the gripper's
    next state message, which comes far less often than the arm's, and must not slow the arm's polling."""

    def __init__(self, name: str, read: Callable[[], float]) -> None:
        self.name, self._read = name, read
        self.width = read()  # the first read in the caller's thread: a failure shows at connect()
        self._error: Exception | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"{name} gripper", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.01):  # at most 100 reads a second, whether or not a read blocks
            try:
                self.width = self._read()
            except Exception as err:  # handed to the next state()
                self._error = err
                return

    def get(self) -> float:
        if self._error is not None:
            raise DeviceError(self.name, f"reading the gripper failed ({self._error})") from self._error
        return self.width

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


class FrankyRobot:
    """The FCI through franky-control. Options: host, gripper (True), dynamics (0.1: franky's relative
    dynamics factor, the share of the arm's velocity/acceleration/jerk limits a command may use),
    hold_ms (100: a velocity command lasts this long unless renewed, so a silent teleop stops the arm),
    gripper_speed (0.05 m/s)."""

    def __init__(self, host: str, *, gripper: bool = True, dynamics: float = 0.1, hold_ms: int = 100,
                 gripper_speed: float = 0.05) -> None:
        self.address = host
        self.name = f"Franka {host} (franky)"
        self.use_gripper, self.dynamics, self.hold_ms, self.gripper_speed = gripper, dynamics, hold_ms, gripper_speed
        self._fr: Any = None
        self._robot: Any = None
        self._gripper: Any = None
        self._width: _GripperWidth | None = None
        self._width_cmd: float | None = None

    def connect(self) -> None:
        fr = import_or_fail("franky", self.name, "franky")
        try:
            self._robot = fr.Robot(self.address)
            self._robot.relative_dynamics_factor = self.dynamics
            self._gripper = fr.Gripper(self.address) if self.use_gripper else None
            gripper = self._gripper
            self._width = _GripperWidth(self.name, lambda: float(gripper.width)) if gripper is not None else None
        except Exception as err:  # franky.NetworkException, IncompatibleVersionException, ...
            raise DeviceError(self.name, f"cannot connect to the FCI at {self.address} ({err})") from err
        self._fr = fr

    def state(self) -> RobotState:
        try:
            s = self._robot.state
            twist = self._robot.current_cartesian_state.velocity.end_effector_twist
            width = self._width.get() if self._width is not None else 0.0
            return RobotState(
                q=np.asarray(s.q, np.float64).reshape(7), dq=np.asarray(s.dq, np.float64).reshape(7),
                o_t_ee=np.asarray(s.O_T_EE.matrix, np.float64).flatten(order="F"),
                o_dp_ee=np.concatenate([np.asarray(twist.linear, np.float64).reshape(3),
                                        np.asarray(twist.angular, np.float64).reshape(3)]),
                tau_j=np.asarray(s.tau_J, np.float64).reshape(7),
                o_f_ext=np.asarray(s.O_F_ext_hat_K, np.float64).reshape(6),
                gripper_width=width, time_s=float(s.time.to_sec()))
        except Exception as err:
            raise DeviceError(self.name, f"reading the robot state failed ({err})") from err

    def command(self, twist: F64, gripper: float | None) -> None:
        fr = self._fr
        v = _vector(self.name, "command", "twist", twist, 6)
        try:
            motion = fr.CartesianVelocityMotion(fr.Twist(v[:3], v[3:]), duration=fr.Duration(self.hold_ms))
            self._robot.move(motion, asynchronous=True)
            if gripper is not None and self._gripper is not None and _new_width(self._width_cmd, gripper):
                self._gripper.move_async(float(gripper), self.gripper_speed)
                self._width_cmd = float(gripper)
        except Exception as err:
            raise DeviceError(self.name, f"the command failed ({err})") from err

    def close(self) -> None:
        if self._width is not None:
            self._width.close()
            self._width = None
        if self._robot is not None:
            try:
                self._robot.stop()
            finally:
                self._robot = self._gripper = None


class PandaPyRobot:
    """The FCI through panda-py. panda-py has no Cartesian velocity controller, so commands drive its
    Cartesian impedance controller towards a target pose that integrates the commanded twist (the target
    holds when commands stop). Options: host, gripper (True), gripper_speed (0.05 m/s), max_step_s (0.1: the
    longest interval one command integrates, so a late command cannot jump the target)."""

    def __init__(self, host: str, *, gripper: bool = True, gripper_speed: float = 0.05,
                 max_step_s: float = 0.1) -> None:
        self.address = host
        self.name = f"Franka {host} (panda-py)"
        self.use_gripper, self.gripper_speed, self.max_step_s = gripper, gripper_speed, max_step_s
        self._pp: Any = None
        self._panda: Any = None
        self._gripper: Any = None
        self._ctrl: Any = None
        self._model: Any = None
        self._width: _GripperWidth | None = None
        self._target: F64 | None = None
        self._last_cmd = 0.0
        self._width_cmd: float | None = None
        self._frame: Any = None

    def connect(self) -> None:
        pp = import_or_fail("panda_py", self.name, "panda-py")
        try:
            from panda_py import libfranka

            self._panda = pp.Panda(self.address)
            self._model = self._panda.get_model()
            self._frame = libfranka.Frame.kEndEffector
            self._gripper = libfranka.Gripper(self.address) if self.use_gripper else None
            gripper = self._gripper
            self._width = (_GripperWidth(self.name, lambda: float(gripper.read_once().width))
                           if gripper is not None else None)
        except Exception as err:  # libfranka's exceptions reach Python as RuntimeError
            raise DeviceError(self.name, f"cannot connect to the FCI at {self.address} ({err})") from err
        self._pp = pp

    def state(self) -> RobotState:
        try:
            self._panda.refresh_state()  # a no-op while a controller runs (its loop refreshes at 1 kHz)
            s = self._panda.get_state()
            dq = np.asarray(s.dq, np.float64)
            # libfranka has no measured end-effector twist: J(q) dq, J the zero Jacobian (6x7, column-major).
            jac = np.asarray(self._model.zero_jacobian(self._frame, s), np.float64).reshape(7, 6).T
            width = self._width.get() if self._width is not None else 0.0
            return RobotState(q=np.asarray(s.q, np.float64), dq=dq, o_t_ee=np.asarray(s.O_T_EE, np.float64),
                              o_dp_ee=jac @ dq, tau_j=np.asarray(s.tau_J, np.float64),
                              o_f_ext=np.asarray(s.O_F_ext_hat_K, np.float64), gripper_width=width,
                              time_s=float(s.time.to_sec()))
        except Exception as err:
            raise DeviceError(self.name, f"reading the robot state failed ({err})") from err

    def command(self, twist: F64, gripper: float | None) -> None:
        from scipy.spatial.transform import Rotation

        v = _vector(self.name, "command", "twist", twist, 6)
        now = time.monotonic()
        try:
            target = self._target
            if self._ctrl is None or target is None:
                self._ctrl = self._pp.controllers.CartesianImpedance()
                self._panda.start_controller(self._ctrl)
                target = np.asarray(self._panda.get_pose(), np.float64).reshape(4, 4).copy()
                self._target, self._last_cmd = target, now
            dt = min(now - self._last_cmd, self.max_step_s)
            self._last_cmd = now
            target[:3, 3] += v[:3] * dt
            rot = Rotation.from_rotvec(v[3:] * dt) * Rotation.from_matrix(target[:3, :3])
            target[:3, :3] = rot.as_matrix()
            self._ctrl.set_control(target[:3, 3].copy(), rot.as_quat())  # panda-py: quaternion scalar-last
            if gripper is not None and self._gripper is not None and _new_width(self._width_cmd, gripper):
                # libfranka's Gripper.move blocks until the fingers stop: off the teleop's thread.
                threading.Thread(target=self._gripper.move, args=(float(gripper), self.gripper_speed),
                                 daemon=True).start()
                self._width_cmd = float(gripper)
        except Exception as err:
            raise DeviceError(self.name, f"the command failed ({err})") from err

    def close(self) -> None:
        if self._width is not None:
            self._width.close()
            self._width = None
        if self._panda is not None:
            try:
                if self._ctrl is not None:
                    self._panda.stop_controller()
            finally:
                self._panda = self._gripper = self._ctrl = None


def _new_width(last: float | None, width: float) -> bool:
    """A gripper command worth sending: the first one, or one that moves the fingers by over 1 mm."""
    return last is None or abs(width - last) > 1e-3


class RobotDriver:
    """Records a `Robot` at options rate (50 Hz). `robot` is there for the teleop to command."""

    def __init__(self, spec: DeviceSpec, robot: Robot) -> None:
        if spec.role != "robot":
            raise DeviceError(f"Franka {robot.address}", f"role must be robot, not {spec.role!r}")
        self.robot = robot
        self.name = f"Franka {robot.address} ({spec.driver})"
        self.rate = spec.positive(self.name, "rate", 50.0)
        self.streams = (StreamSpec(TOPIC_FRANKA, FRANKA, self.rate), StreamSpec(TOPIC_JOINTS, JOINT_STATE, self.rate),
                        StreamSpec(TOPIC_GRIPPER, JOINT_STATE, self.rate))

    def open(self) -> None:
        self.robot.connect()

    def run(self, emit: Emit, stop: threading.Event, clock: Clock) -> None:
        seq = 0
        offset_ns: int | None = None
        prev: RobotState | None = None
        for _ in ticks(self.rate, stop):
            st = self.robot.state()
            log_ns = clock.now_ns()
            if prev is not None and st.time_s == prev.time_s:
                continue  # the bridge served the state of the previous poll again: no new measurement
            robot_ns = round(st.time_s * 1e9)
            if offset_ns is None or (prev is not None and st.time_s < prev.time_s):
                offset_ns = log_ns - robot_ns
            header_ns = robot_ns + offset_ns
            fs = FrankaSample(q=st.q, dq=st.dq, o_t_ee=st.o_t_ee, o_dp_ee=st.o_dp_ee, tau_j=st.tau_j,
                              o_f_ext=st.o_f_ext, m_load=0.0, time_s=st.time_s)
            emit(Record(TOPIC_FRANKA, "franka", log_ns, header_ns, seq, "", fs))
            emit(Record(TOPIC_JOINTS, "joints", log_ns, header_ns, seq, "", Joints(ARM_JOINTS, st.q, st.dq, st.tau_j)))
            half = st.gripper_width / 2
            speed = 0.0
            if prev is not None and st.time_s > prev.time_s:
                speed = (st.gripper_width - prev.gripper_width) / (st.time_s - prev.time_s) / 2
            fingers = Joints(FINGER_JOINTS, np.full(2, half), np.full(2, speed), np.zeros(2))
            emit(Record(TOPIC_GRIPPER, "joints", log_ns, header_ns, seq, "", fingers))
            prev = st
            seq += 1

    def close(self) -> None:
        self.robot.close()


def make(spec: DeviceSpec) -> RobotDriver:
    """franka-bridge (options url or zmq, timeout_s), franky or panda-py (option host)."""
    if spec.driver == "franka-bridge":
        robot: Robot = BridgeRobot(url=spec.option("url", None), zmq=spec.option("zmq", None),
                                   timeout_s=spec.positive("Franka bridge", "timeout_s", 1.0))
        return RobotDriver(spec, robot)
    if spec.driver not in ("franky", "panda-py"):
        raise DeviceError(f"robot driver {spec.driver!r}", "unknown; use franka-bridge, franky or panda-py")
    host = spec.option("host", None)
    if not host:
        raise DeviceError(f"Franka ({spec.driver})", "give the robot's FCI address as option host")
    device = f"Franka {host} ({spec.driver})"
    gripper = spec.option("gripper", True)
    if not isinstance(gripper, bool):
        raise DeviceError(device, f"option gripper must be true or false, not {gripper!r}")
    speed = spec.positive(device, "gripper_speed", 0.05)
    if spec.driver == "franky":
        robot = FrankyRobot(str(host), gripper=gripper, gripper_speed=speed,
                            dynamics=spec.positive(device, "dynamics", 0.1),
                            hold_ms=int(spec.positive(device, "hold_ms", 100)))
    else:
        robot = PandaPyRobot(str(host), gripper=gripper, gripper_speed=speed,
                             max_step_s=spec.positive(device, "max_step_s", 0.1))
    return RobotDriver(spec, robot)
