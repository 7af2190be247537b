"""The real device drivers of `tactool record`: missing libraries and absent devices fail with a DeviceError
that names the device and the extra; the RealSense pipeline plays a recording made with librealsense's own
recorder; the Franka bridge is driven against real HTTP and ZMQ servers on the loopback interface."""

from __future__ import annotations

import ctypes.util
import json
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tactool.messages import ros as rosmsg
from tactool.messages.records import (
    ARM_JOINTS,
    FINGER_JOINTS,
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOINTS,
    TOPIC_WRIST,
    Record,
)
from tactool.record.drivers import make_driver
from tactool.record.drivers.base import DeviceError, DeviceSpec, HostClock, import_or_fail
from tactool.record.drivers.robot import BridgeRobot, RobotDriver
from tests.helpers import free_port

# ---------------------------------------------------------------- not installed

NOT_INSTALLED = [
    ("pyrealsense2", DeviceSpec("realsense", "wrist", "123456"), "realsense", "RealSense 123456 (wrist)"),
    ("xensesdk", DeviceSpec("xense", "tactile_left", "OG000123"), "xense", "Xense OG000123 (tactile_left)"),
    ("pyspacemouse", DeviceSpec("spacemouse", "spacemouse"), "spacemouse", "SpaceMouse"),
    ("zmq", DeviceSpec("franka-bridge", "robot", options={"zmq": "tcp://127.0.0.1:5555"}), "franka-bridge",
     "tcp://127.0.0.1:5555"),
    ("franky", DeviceSpec("franky", "robot", options={"host": "172.16.0.2"}), "franky", "172.16.0.2"),
    ("panda_py", DeviceSpec("panda-py", "robot", options={"host": "172.16.0.2"}), "panda-py", "172.16.0.2"),
]


@pytest.mark.parametrize(("module", "spec", "extra", "device"), NOT_INSTALLED, ids=[m for m, *_ in NOT_INSTALLED])
def test_missing_library_names_device_and_extra(monkeypatch: pytest.MonkeyPatch, module: str, spec: DeviceSpec,
                                                extra: str, device: str) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    driver = make_driver(spec)
    with pytest.raises(DeviceError) as info:
        driver.open()
    msg = str(info.value)
    assert device in msg
    assert f"pip install 'tactool[{extra}]'" in msg
    assert f"{module!r} is not installed" in msg


@pytest.mark.parametrize("error", ["ImportError", "OSError"])
def test_missing_system_library_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: str) -> None:
    # a package that is installed but whose compiled part cannot load the shared library it links
    (tmp_path / "needs_libfoo.py").write_text(
        f"raise {error}('libfoo-1.0.so.0: cannot open shared object file: No such file or directory')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(DeviceError) as info:
        import_or_fail("needs_libfoo", "RealSense 1 (wrist)", "realsense")
    msg = str(info.value)
    assert msg.startswith("RealSense 1 (wrist): the Python package 'needs_libfoo' is installed but cannot load")
    assert "libfoo-1.0.so.0" in msg and "package manager" in msg and "pip install" not in msg


def test_bad_roles_and_options() -> None:
    with pytest.raises(DeviceError, match="role must be one of third_person, wrist"):
        make_driver(DeviceSpec("realsense", "tactile_left"))
    with pytest.raises(DeviceError, match="role must be one of tactile_left, tactile_right"):
        make_driver(DeviceSpec("xense", "wrist"))
    with pytest.raises(DeviceError, match="role must be robot"):
        make_driver(DeviceSpec("franka-bridge", "wrist", options={"url": "http://127.0.0.1:1"}))
    with pytest.raises(DeviceError, match="exactly one of the options url"):
        make_driver(DeviceSpec("franka-bridge", "robot"))
    with pytest.raises(DeviceError, match="option host"):
        make_driver(DeviceSpec("franky", "robot"))
    with pytest.raises(DeviceError, match=r"RealSense 1 \(wrist\): option fps must be a positive number, not 'x'"):
        make_driver(DeviceSpec("realsense", "wrist", "1", {"fps": "x"}))
    with pytest.raises(DeviceError, match="option rate must be a positive number, not 0"):
        make_driver(DeviceSpec("spacemouse", "spacemouse", options={"rate": 0}))
    with pytest.raises(DeviceError, match="option gripper must be true or false, not 'no'"):
        make_driver(DeviceSpec("panda-py", "robot", options={"host": "172.16.0.2", "gripper": "no"}))


# ---------------------------------------------------------------- RealSense


def _pyrealsense2() -> Any:
    """pyrealsense2, or a skip saying why it cannot be used here (not installed, or libusb missing)."""
    try:
        import pyrealsense2
    except ModuleNotFoundError:
        pytest.skip("pyrealsense2 is not installed (extra realsense)")
    except ImportError as err:
        pytest.skip(f"pyrealsense2 cannot load a system library ({err}); `make system` installs libusb-1.0-0")
    return pyrealsense2


def _record_realsense(path: Path, frames: int, width: int = 64, height: int = 48, fps: int = 30) -> float:
    """A librealsense recording of a software device (serial SW123): frame i is filled with 10 * i and
    numbered 100 + i, stamped in the global time domain 1/fps apart. Returns the first stamp [ms]."""
    rs = _pyrealsense2()
    dev = rs.software_device()
    dev.register_info(rs.camera_info.serial_number, "SW123")
    sensor = dev.add_sensor("Color")
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = (
        rs.stream.color, 0, 0, width, height, fps, 3, rs.format.rgb8)
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = width, height, 50.0, 50.0, width / 2, height / 2
    vs.intrinsics = intr
    profile = sensor.add_video_stream(vs)
    recorder = rs.recorder(str(path), dev)
    sensor.open(profile)
    sensor.start(rs.frame_queue(frames + 1))
    t0 = time.time() * 1000.0
    for i in range(frames):
        f = rs.software_video_frame()
        f.pixels = np.full((height, width, 3), 10 * i, np.uint8)
        f.bpp, f.stride, f.timestamp = 3, width * 3, t0 + i * 1000.0 / fps
        f.domain, f.frame_number = rs.timestamp_domain.global_time, 100 + i
        f.profile = profile.as_video_stream_profile()
        sensor.on_video_frame(f)
        time.sleep(1.0 / fps)
    sensor.stop()
    sensor.close()
    del recorder  # the recording is complete once the recorder is gone
    return t0


def _run(driver: Any, until: Callable[[list[Record]], bool], timeout_s: float = 10.0) -> list[Record]:
    """driver.run in a thread, as the recorder runs it, until `until(records)` or the timeout."""
    records: list[Record] = []
    stop = threading.Event()
    errors: list[BaseException] = []

    def target() -> None:
        try:
            driver.run(records.append, stop, HostClock())
        except BaseException as err:  # handed to the test thread
            errors.append(err)

    thread = threading.Thread(target=target)
    thread.start()
    deadline = time.monotonic() + timeout_s
    while not until(records) and time.monotonic() < deadline and thread.is_alive():
        time.sleep(0.01)
    stop.set()
    thread.join(5.0)
    assert not thread.is_alive(), "run() did not return after stop was set"
    if errors:
        raise errors[0]
    return records


def test_realsense_empty_device_list() -> None:
    rs = _pyrealsense2()
    if len(rs.context().query_devices()) > 0:
        pytest.skip("a RealSense camera is connected")
    for serial in ("123456", None):
        with pytest.raises(DeviceError) as info:
            make_driver(DeviceSpec("realsense", "third_person", serial)).open()
        msg = str(info.value)
        assert "no RealSense device found" in msg and "role third_person" in msg and "tactool[realsense]" in msg
        assert ("serial 123456" if serial else "any serial") in msg


def test_realsense_playback_through_the_pipeline(tmp_path: Path) -> None:
    bag = tmp_path / "wrist.db3"
    _record_realsense(bag, frames=5)
    opts = {"playback": str(bag), "width": 64, "height": 48, "fps": 30, "timeout_ms": 100, "stall_s": 0.3}
    driver = make_driver(DeviceSpec("realsense", "wrist", "SW123", opts))
    assert driver.streams[0].topic == TOPIC_WRIST and driver.streams[0].image
    driver.open()
    try:
        # The recording lasts 0.17 s; past its end the driver waits for stop (no stall error, no more frames).
        records = _run(driver, lambda r: False, timeout_s=1.5)
    finally:
        driver.close()
    assert [r.seq for r in records] == [100, 101, 102, 103, 104]
    for i, rec in enumerate(records):
        assert (rec.kind, rec.topic, rec.encoding, rec.frame_id) == ("image", TOPIC_WRIST, "rgb8",
                                                                     "camera_wrist_color_optical_frame")
        assert rec.data.shape == (48, 64, 3) and rec.data.dtype == np.uint8
        assert (rec.data == 10 * i).all()  # each a copy, not the pool's reused buffer
        msgtype, raw = rosmsg.serialize(rec, "ros2")
        msg = rosmsg.typestore("ros2").deserialize_cdr(bytes(raw), msgtype)
        assert (msg.height, msg.width, msg.encoding, msg.step) == (48, 64, "rgb8", 64 * 3)
    # A recording's stamps are shifted to the first frame's receive time, keeping their spacing.
    assert records[0].header_ns == records[0].log_ns
    spacing = np.diff([r.header_ns for r in records]) / 1e6
    np.testing.assert_allclose(spacing, 1000 / 30, atol=0.01)


def test_realsense_playback_serial_and_file_checked(tmp_path: Path) -> None:
    bag = tmp_path / "cam.db3"
    _record_realsense(bag, frames=1)
    opts = {"playback": str(bag), "width": 64, "height": 48, "fps": 30}
    with pytest.raises(DeviceError, match=r"serial 999 is not in .*cam\.db3 \(present: SW123\)"):
        make_driver(DeviceSpec("realsense", "wrist", "999", opts)).open()
    with pytest.raises(DeviceError, match="cannot start the colour stream 1280x720"):
        make_driver(DeviceSpec("realsense", "wrist", None, {**opts, "width": 1280, "height": 720})).open()
    with pytest.raises(DeviceError, match="does not exist"):
        make_driver(DeviceSpec("realsense", "wrist", None, {"playback": str(tmp_path / "none.db3")})).open()


# ---------------------------------------------------------------- Xense


def test_xense_without_device() -> None:
    sdk = pytest.importorskip("xensesdk")  # a 470 MB install with its own numpy/opencv pins: not in `record`
    if sdk.Sensor.scanSerialNumber():
        pytest.skip("a Xense sensor is connected")
    for serial in ("OG000123", None):
        with pytest.raises(DeviceError) as info:
            make_driver(DeviceSpec("xense", "tactile_right", serial)).open()
        msg = str(info.value)
        assert "no Xense sensor found (role tactile_right" in msg and "tactool[xense]" in msg
        assert ("serial OG000123" if serial else "any serial") in msg


# ---------------------------------------------------------------- SpaceMouse


def test_spacemouse_without_device() -> None:
    pytest.importorskip("pyspacemouse")
    driver = make_driver(DeviceSpec("spacemouse", "spacemouse"))
    with pytest.raises(DeviceError) as info:
        driver.open()
    msg = str(info.value)
    assert msg.startswith("SpaceMouse: ") and "tactool[spacemouse]" in msg
    if ctypes.util.find_library("hidapi-hidraw") is None:
        assert "hidapi" in msg and "libhidapi-hidraw0" in msg
    else:
        assert "no SpaceMouse found" in msg


# ---------------------------------------------------------------- the Franka bridge


def _state_doc(t: float) -> dict[str, Any]:
    """A bridge state reply at robot time t: values that move with t, so each poll is told apart."""
    pose = np.eye(4)
    pose[:3, 3] = [0.3 + t, 0.0, 0.5]
    return {"q": [0.1 * i + t for i in range(7)], "dq": [0.01 * i for i in range(7)],
            "O_T_EE": pose.flatten(order="F").tolist(), "O_dP_EE": [0.05, 0, 0, 0, 0, 0.1],
            "tau_J": [float(i) for i in range(7)], "O_F_ext_hat_K": [0, 0, -2.5, 0, 0, 0],
            "gripper_width": 0.08 - t, "time": 1234.5 + t}


class Bridge:
    """What a bridge on the robot's PC does, minus the robot: its state advances 1 ms per request."""

    def __init__(self, drop: str | None = None, frozen: bool = False) -> None:
        self.drop, self.frozen = drop, frozen
        self.commands: list[dict[str, Any]] = []
        self.requests = 0

    def state(self) -> dict[str, Any]:
        self.requests += 1
        doc = _state_doc(0.0 if self.frozen else self.requests * 1e-3)
        if self.drop:
            doc.pop(self.drop)
        return doc


@pytest.fixture
def http_bridge() -> Iterator[Callable[..., tuple[str, Bridge]]]:
    servers: list[ThreadingHTTPServer] = []

    def start(**kwargs: Any) -> tuple[str, Bridge]:
        bridge = Bridge(**kwargs)

        class Handler(BaseHTTPRequestHandler):
            def _reply(self, code: int, doc: Any) -> None:
                body = json.dumps(doc).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:
                self._reply(200, bridge.state()) if self.path == "/state" else self._reply(404, {"error": "no"})

            def do_POST(self) -> None:
                doc = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                bridge.commands.append(doc)
                self._reply(200, {"error": "gripper busy"} if doc["gripper"] == -1 else {"ok": True})

            def log_message(self, *args: Any) -> None:
                pass

        server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=server.serve_forever, args=(0.02,), daemon=True).start()
        servers.append(server)
        return f"http://127.0.0.1:{server.server_address[1]}", bridge

    yield start
    for server in servers:
        server.shutdown()
        server.server_close()


def test_bridge_http_state_and_command(http_bridge: Callable[..., tuple[str, Bridge]]) -> None:
    url, bridge = http_bridge()
    robot = BridgeRobot(url=url, timeout_s=2.0)
    robot.connect()
    st = robot.state()
    want = _state_doc(2e-3)  # connect() asked once already
    np.testing.assert_array_equal(st.q, want["q"])
    np.testing.assert_array_equal(st.o_t_ee, want["O_T_EE"])
    assert (st.q.shape, st.dq.shape, st.o_t_ee.shape, st.o_dp_ee.shape, st.tau_j.shape, st.o_f_ext.shape) == (
        (7,), (7,), (16,), (6,), (7,), (6,))
    assert (st.gripper_width, st.time_s) == (pytest.approx(0.078), pytest.approx(1234.502))
    robot.command(np.array([0.01, -0.02, 0.03, 0.0, 0.1, -0.2]), 0.04)
    robot.command(np.zeros(6), None)
    assert bridge.commands == [{"twist": [0.01, -0.02, 0.03, 0.0, 0.1, -0.2], "gripper": 0.04},
                               {"twist": [0.0] * 6, "gripper": None}]
    with pytest.raises(DeviceError, match="refused the command: gripper busy"):
        robot.command(np.zeros(6), -1)
    with pytest.raises(DeviceError, match="field 'twist' has 3 values, expected 6"):
        robot.command(np.zeros(3), None)


def test_robot_driver_records_three_topics(http_bridge: Callable[..., tuple[str, Bridge]]) -> None:
    url, _ = http_bridge()
    driver = make_driver(DeviceSpec("franka-bridge", "robot", options={"url": url, "rate": 100}))
    assert isinstance(driver, RobotDriver)
    assert [s.topic for s in driver.streams] == [TOPIC_FRANKA, TOPIC_JOINTS, TOPIC_GRIPPER]
    driver.open()
    try:
        records = _run(driver, lambda r: len(r) >= 30)
    finally:
        driver.close()
    by_topic = {t: [r for r in records if r.topic == t] for t in (TOPIC_FRANKA, TOPIC_JOINTS, TOPIC_GRIPPER)}
    n = len(by_topic[TOPIC_FRANKA])
    assert n >= 10 and all(len(v) in (n, n - 1) for v in by_topic.values())  # stop may fall between emits
    franka, joints, gripper = (by_topic[t][: n - 1] for t in (TOPIC_FRANKA, TOPIC_JOINTS, TOPIC_GRIPPER))
    assert [r.seq for r in franka] == list(range(n - 1))
    store = rosmsg.typestore("ros2")
    for f, j, g in zip(franka, joints, gripper, strict=True):
        assert (f.kind, j.kind, g.kind) == ("franka", "joints", "joints")
        assert f.data.q.shape == (7,) and f.data.o_t_ee.shape == (16,) and f.data.o_f_ext.shape == (6,)
        assert j.data.names == ARM_JOINTS and g.data.names == FINGER_JOINTS
        np.testing.assert_array_equal(j.data.position, f.data.q)
        np.testing.assert_allclose(g.data.position, [(0.08 - (f.data.time_s - 1234.5)) / 2] * 2)
        for rec in (f, j, g):
            msgtype, raw = rosmsg.serialize(rec, "ros2")
            msg = store.deserialize_cdr(bytes(raw), msgtype)
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == rec.header_ns
        np.testing.assert_allclose(msg.position, g.data.position)
    state = store.deserialize_cdr(bytes(rosmsg.serialize(franka[-1], "ros2")[1]), rosmsg.FRANKA)
    np.testing.assert_allclose(state.o_t_ee, franka[-1].data.o_t_ee)
    assert state.time == pytest.approx(franka[-1].data.time_s)
    # Header stamps: robot time, anchored at the first state's receive time.
    assert franka[0].header_ns == franka[0].log_ns
    robot_ns = np.array([round(r.data.time_s * 1e9) for r in franka])
    np.testing.assert_array_equal(np.array([r.header_ns for r in franka]) - franka[0].header_ns,
                                  robot_ns - robot_ns[0])


def test_robot_driver_skips_repeated_state(http_bridge: Callable[..., tuple[str, Bridge]]) -> None:
    url, bridge = http_bridge(frozen=True)
    driver = make_driver(DeviceSpec("franka-bridge", "robot", options={"url": url, "rate": 200}))
    driver.open()
    records = _run(driver, lambda r: bridge.requests >= 10)
    driver.close()
    assert [r.topic for r in records] == [TOPIC_FRANKA, TOPIC_JOINTS, TOPIC_GRIPPER]


def test_bridge_http_dead_address_and_missing_field(http_bridge: Callable[..., tuple[str, Bridge]]) -> None:
    dead = f"http://127.0.0.1:{free_port()}"
    driver = make_driver(DeviceSpec("franka-bridge", "robot", options={"url": dead, "timeout_s": 0.5}))
    with pytest.raises(DeviceError, match=f"no answer from {dead}/state within 0.5 s"):
        driver.open()
    url, _ = http_bridge(drop="tau_J")
    with pytest.raises(DeviceError, match=f"{url}/state: the reply misses field\\(s\\) tau_J"):
        BridgeRobot(url=url).connect()


@pytest.fixture
def zmq_bridge() -> Iterator[tuple[str, Bridge, Callable[[str | None], None]]]:
    zmq = pytest.importorskip("zmq")
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REP)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    bridge = Bridge()
    done = threading.Event()

    def serve() -> None:
        while not done.is_set():
            if not sock.poll(20):
                continue
            req = sock.recv_json()
            if req["op"] == "state":
                sock.send_json(bridge.state())
            else:
                bridge.commands.append(req)
                sock.send_json({"ok": True})

    def drop(field: str | None) -> None:
        bridge.drop = field

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{port}", bridge, drop
    done.set()
    thread.join(2.0)
    sock.close(linger=0)
    ctx.term()


def test_bridge_zmq(zmq_bridge: tuple[str, Bridge, Callable[[str | None], None]]) -> None:
    address, bridge, drop = zmq_bridge
    driver = make_driver(DeviceSpec("franka-bridge", "robot", options={"zmq": address, "rate": 100}))
    assert isinstance(driver, RobotDriver)
    driver.open()
    try:
        st = driver.robot.state()
        np.testing.assert_array_equal(st.tau_j, _state_doc(0.0)["tau_J"])
        assert st.time_s == pytest.approx(1234.502)
        driver.robot.command(np.array([0.1, 0, 0, 0, 0, 0.5]), 0.02)
        assert bridge.commands == [{"op": "command", "twist": [0.1, 0.0, 0.0, 0.0, 0.0, 0.5], "gripper": 0.02}]
        records = _run(driver, lambda r: len(r) >= 9)
        assert {r.kind for r in records} == {"franka", "joints"} and len(records) >= 9
        drop("O_T_EE")
        with pytest.raises(DeviceError, match=f"{address} state: the reply misses field\\(s\\) O_T_EE"):
            driver.robot.state()
    finally:
        driver.close()


def test_bridge_zmq_dead_address() -> None:
    pytest.importorskip("zmq")
    dead = f"tcp://127.0.0.1:{free_port()}"
    driver = make_driver(DeviceSpec("franka-bridge", "robot", options={"zmq": dead, "timeout_s": 0.2}))
    assert isinstance(driver, RobotDriver)
    try:
        with pytest.raises(DeviceError, match=f"no answer from {dead} within 0.2 s to 'state'"):
            driver.open()
        with pytest.raises(DeviceError, match="no answer"):  # the fresh socket after a timeout still works
            driver.robot.state()
    finally:
        driver.close()


# ---------------------------------------------------------------- libfranka through franky / panda-py


@pytest.mark.parametrize(("module", "driver_name"), [("franky", "franky"), ("panda_py", "panda-py")])
def test_libfranka_robot_without_fci(module: str, driver_name: str) -> None:
    pytest.importorskip(module)
    port = 1337  # libfranka's FCI port: nothing listens on it on the loopback interface of a test machine
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", port)) == 0:
            pytest.skip("something listens on 127.0.0.1:1337")
    driver = make_driver(DeviceSpec(driver_name, "robot", options={"host": "127.0.0.1"}))
    with pytest.raises(DeviceError, match=rf"Franka 127\.0\.0\.1 \({driver_name}\): cannot connect to the FCI at "
                                          r"127\.0\.0\.1 \(libfranka: "):
        driver.open()


def test_gripper_width_is_read_in_its_own_thread() -> None:
    from tactool.record.drivers.robot import _GripperWidth

    reads = iter([0.08, 0.07, 0.06])

    def read() -> float:
        try:
            return next(reads)
        except StopIteration:
            raise OSError("gripper connection lost") from None

    watch = _GripperWidth("Franka 172.16.0.2 (franky)", read)
    assert watch.width == 0.08  # the first read happens in the caller's thread
    deadline = time.monotonic() + 2.0
    while watch._error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(DeviceError, match=r"\(franky\): reading the gripper failed \(gripper connection lost\)"):
        watch.get()
    assert watch.width == 0.06
    watch.close()


# ---------------------------------------------------------------- teleop and a recording through the bridge

def test_teleop_scales_the_puck_and_presses_the_gripper(http_bridge: Callable[..., tuple[str, Bridge]]) -> None:
    from tactool.messages.records import TOPIC_JOY, V_MAX, W_MAX
    from tactool.record.teleop import Teleop

    url, bridge = http_bridge()
    robot = BridgeRobot(url=url, timeout_s=2.0)
    robot.connect()
    warnings: list[str] = []
    teleop = Teleop(robot, warnings.append, rate=50.0)
    axes = np.array([0.5, -1.0, 0.0, 0.0, 0.2, 0.0])
    teleop.observe(Record(TOPIC_JOY, "joy", 0, 0, 0, "", (axes, np.array([1, 0], np.int32))))
    stop = threading.Event()
    teleop.start(stop)
    time.sleep(0.3)
    teleop.observe(Record(TOPIC_JOY, "joy", 0, 0, 1, "", (axes, np.array([0, 1], np.int32))))
    time.sleep(0.2)
    stop.set()
    teleop.join(5.0)
    sent = list(bridge.commands)
    assert len(sent) >= 10 and warnings == []
    np.testing.assert_allclose(sent[0]["twist"], np.r_[axes[:3] * V_MAX, axes[3:] * W_MAX])
    assert [c["gripper"] for c in sent if c["gripper"] is not None] == [0.0, 0.08]  # once per press
    assert sent[-1] == {"twist": [0.0] * 6, "gripper": None}  # the session ends at rest


def test_teleop_stops_commanding_on_a_stale_puck_and_a_dead_link(http_bridge: Callable[..., tuple[str, Bridge]]) \
        -> None:
    from tactool.messages.records import TOPIC_TWIST
    from tactool.record.teleop import Teleop

    url, _ = http_bridge()
    robot = BridgeRobot(url=url, timeout_s=2.0)
    robot.connect()
    teleop = Teleop(robot, lambda _: None, stale_s=0.1)
    teleop.observe(Record(TOPIC_TWIST, "twist", 0, 0, 0, "", np.ones(6)))
    assert np.abs(teleop.command()[0]).sum() > 0
    time.sleep(0.15)
    np.testing.assert_array_equal(teleop.command()[0], np.zeros(6))
    dead = BridgeRobot(url=f"http://127.0.0.1:{free_port()}", timeout_s=0.3)
    warnings: list[str] = []
    t = Teleop(dead, warnings.append)
    stop = threading.Event()
    t.start(stop)
    t.join(5.0)
    stop.set()
    assert t.failed is not None and "127.0.0.1" in t.failed and t.sent == 0
    assert warnings and warnings[0].startswith("teleop stopped")


def test_record_a_robot_behind_the_bridge(http_bridge: Callable[..., tuple[str, Bridge]], tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from tactool.cli import app
    from tactool.sources.mcap import McapSource

    url, _ = http_bridge()
    rig = tmp_path / "rig.yaml"
    rig.write_text(f"version: 1\noperator: ana\ndevices:\n  - {{driver: franka-bridge, role: robot, "
                   f"options: {{url: '{url}'}}}}\n")
    res = CliRunner().invoke(app, ["record", "--rig", str(rig), "--num-episodes", "1", "--seconds", "1.0",
                                   "--task", "hold still", "--out", str(tmp_path / "rec"), "--json"])
    assert res.exit_code == 0, res.output
    ep = json.loads(res.stdout)["episodes"][0]
    assert ep["operator"] == "ana" and ep["check"]["contact"] is None  # no tactile sensor in this rig
    assert 40 <= ep["check"]["streams"][TOPIC_FRANKA]["count"] <= 60
    with McapSource(Path(ep["file"])) as src:
        counts = {t.name: t.count for t in src.topics()}
        task = [m.msg.data for m in src.messages(["/task"])]
    assert counts[TOPIC_FRANKA] == counts[TOPIC_JOINTS] == counts[TOPIC_GRIPPER] == \
        ep["check"]["streams"][TOPIC_FRANKA]["count"]
    assert task == ["hold still"]


def test_teleop_needs_a_spacemouse_and_known_settings(http_bridge: Callable[..., tuple[str, Bridge]],
                                                      tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from tactool.cli import app

    url, bridge = http_bridge()
    rig = tmp_path / "rig.yaml"
    mouse = "  - {driver: spacemouse, role: spacemouse}\n"
    for teleop, devices, message in [("{}", "", "teleop: needs a robot"),
                                     ("{v_max: 0.1, speed: 2}", mouse, "teleop: unknown setting 'speed'"),
                                     ("{v_max: fast}", mouse, "teleop.v_max: must be a number")]:
        rig.write_text(f"version: 1\nteleop: {teleop}\ndevices:\n  - {{driver: franka-bridge, role: robot, "
                       f"options: {{url: '{url}'}}}}\n{devices}")
        res = CliRunner().invoke(app, ["record", "--rig", str(rig), "--num-episodes", "1", "--seconds", "1",
                                       "--out", str(tmp_path / "rec")])
        assert res.exit_code == 1 and message in str(res.exception) and "rig.yaml" in str(res.exception)
    assert bridge.requests == 0 and not (tmp_path / "rec").exists()  # refused before any device was opened
