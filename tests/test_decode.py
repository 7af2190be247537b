"""Decoders on message objects as rosbags and mcap_ros2 give them (built here without any file)."""

from __future__ import annotations

from types import SimpleNamespace as NS
from typing import Any

import cv2
import numpy as np
import pytest

from tactool.decode import (
    JointSample,
    JoySample,
    RobotSample,
    TwistSample,
    decode_image,
    decode_lowdim,
    header_stamp_ns,
    image_meta,
    is_image_type,
    lowdim_kind,
)

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(6, 8, 3), dtype=np.uint8)


def raw_msg(encoding: str, pixels: np.ndarray, pad: int = 0, *, as_bytes: bool = False) -> Any:
    h = pixels.shape[0]
    rows = pixels.reshape(h, -1)
    step = rows.shape[1] + pad
    buf = np.zeros((h, step), dtype=np.uint8)
    buf[:, : rows.shape[1]] = rows
    data: Any = buf.tobytes() if as_bytes else buf.reshape(-1)
    return NS(header=NS(stamp=NS(sec=1, nanosec=5), frame_id="cam"), height=h, width=pixels.shape[1],
              encoding=encoding, is_bigendian=0, step=step, data=data)


@pytest.mark.parametrize("pad", [0, 5])
@pytest.mark.parametrize("as_bytes", [False, True])
def test_raw_encodings_give_rgb(pad: int, as_bytes: bool) -> None:
    cases = {
        "rgb8": RGB,
        "bgr8": RGB[..., ::-1],
        "rgba8": np.dstack([RGB, np.full(RGB.shape[:2], 7, np.uint8)]),
        "bgra8": np.dstack([RGB[..., ::-1], np.full(RGB.shape[:2], 7, np.uint8)]),
    }
    for enc, pixels in cases.items():
        out = decode_image("sensor_msgs/msg/Image", raw_msg(enc, np.ascontiguousarray(pixels), pad, as_bytes=as_bytes))
        assert out.dtype == np.uint8 and out.flags.c_contiguous and out.flags.writeable
        np.testing.assert_array_equal(out, RGB, err_msg=enc)
    gray = RGB[..., 0].copy()
    out = decode_image("sensor_msgs/Image", raw_msg("mono8", gray, pad, as_bytes=as_bytes))  # ROS1 spelling
    assert out.shape == (6, 8, 3)
    np.testing.assert_array_equal(out[..., 2], gray)


def test_yuv422_solid_colour() -> None:
    r, g, b = 200, 120, 40  # BT.601 video range, as cameras send it
    y, u, v = 16 + 0.257 * r + 0.504 * g + 0.098 * b, 128 - 0.148 * r - 0.291 * g + 0.439 * b, \
        128 + 0.439 * r - 0.368 * g - 0.071 * b
    uyvy = np.zeros((4, 6, 2), np.uint8)
    uyvy[..., 1] = round(y)
    uyvy[:, 0::2, 0] = round(u)
    uyvy[:, 1::2, 0] = round(v)
    out = decode_image("sensor_msgs/msg/Image", raw_msg("yuv422", uyvy))
    assert np.abs(out.astype(int) - [r, g, b]).max() <= 3


def test_image_meta_is_cheap_and_validates() -> None:
    meta = image_meta("sensor_msgs/msg/Image", raw_msg("bgr8", RGB))
    assert (meta.width, meta.height, meta.encoding) == (8, 6, "bgr8")
    huge = raw_msg("rgb8", RGB)
    huge.width = 100_000
    with pytest.raises(ValueError, match="beyond 16384"):
        image_meta("sensor_msgs/msg/Image", huge)
    with pytest.raises(ValueError, match="beyond 16384"):
        decode_image("sensor_msgs/msg/Image", huge)


def test_bad_raw_images() -> None:
    with pytest.raises(ValueError, match=r"unsupported image encoding '16UC1'.*rgb8.*bgr8"):
        decode_image("sensor_msgs/msg/Image", raw_msg("16UC1", RGB))
    short = raw_msg("rgb8", RGB)
    short.data = short.data[:-1]
    with pytest.raises(ValueError, match="expected height x step"):
        decode_image("sensor_msgs/msg/Image", short)
    narrow = raw_msg("rgb8", RGB)
    narrow.step = 5
    with pytest.raises(ValueError, match="row step"):
        decode_image("sensor_msgs/msg/Image", narrow)
    empty = raw_msg("rgb8", RGB)
    empty.height = 0
    with pytest.raises(ValueError, match="no pixels"):
        decode_image("sensor_msgs/msg/Image", empty)


@pytest.mark.parametrize("kind", ["jpeg", "png"])
def test_compressed(kind: str) -> None:
    img = np.zeros((16, 24, 3), np.uint8)
    img[:, :12] = (200, 30, 60)  # RGB
    ok, enc = cv2.imencode(".jpg" if kind == "jpeg" else ".png", img[..., ::-1].copy())
    assert ok
    msg = NS(header=NS(stamp=NS(sec=0, nanosec=0)), format=f"bgr8; {kind} compressed bgr8", data=enc.reshape(-1))
    meta = image_meta("sensor_msgs/msg/CompressedImage", msg)
    assert (meta.encoding, meta.width, meta.height) == (kind, 24, 16)
    out = decode_image("sensor_msgs/msg/CompressedImage", msg)
    assert out.shape == (16, 24, 3)
    tol = 0 if kind == "png" else 12
    assert np.abs(out[4:12, 2:8].astype(int) - [200, 30, 60]).max() <= tol
    msg.data = bytes(enc.reshape(-1))  # mcap_ros2 gives bytes
    assert decode_image("sensor_msgs/CompressedImage", msg).shape == (16, 24, 3)


def test_bad_compressed() -> None:
    with pytest.raises(ValueError, match="not a valid jpeg"):
        decode_image("sensor_msgs/msg/CompressedImage", NS(format="jpeg", data=b"\x00" * 50))
    with pytest.raises(ValueError, match="unsupported format 'webp'"):
        decode_image("sensor_msgs/msg/CompressedImage", NS(format="webp", data=b"RIFF0000WEBP"))
    with pytest.raises(ValueError, match="depth"):
        decode_image("sensor_msgs/msg/CompressedImage", NS(format="16UC1; compressedDepth", data=b"\x89PNG\r\n\x1a\n"))
    _, enc = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    truncated = NS(format="png", data=bytes(enc.reshape(-1))[:40])
    with pytest.raises(ValueError, match="could not be decoded"):
        decode_image("sensor_msgs/msg/CompressedImage", truncated)
    png = bytearray(enc.reshape(-1).tobytes())
    png[16:24] = (50_000).to_bytes(4, "big") + (8).to_bytes(4, "big")  # absurd IHDR width
    with pytest.raises(ValueError, match="beyond 16384"):
        decode_image("sensor_msgs/msg/CompressedImage", NS(format="png", data=bytes(png)))


def test_unknown_type() -> None:
    assert not is_image_type("std_msgs/msg/String")
    with pytest.raises(ValueError, match="no image decoder"):
        decode_image("std_msgs/msg/String", NS())
    with pytest.raises(ValueError, match="no low-dimensional decoder"):
        decode_lowdim("std_msgs/msg/String", NS())


def _column_major(t: np.ndarray) -> list[float]:
    return list(t.T.reshape(-1))


T = np.array([[0.0, -1.0, 0.0, 0.3], [1.0, 0.0, 0.0, -0.1], [0.0, 0.0, 1.0, 0.5], [0.0, 0.0, 0.0, 1.0]])


def test_franka_state_ros1_and_ros2_names() -> None:
    q = np.arange(7) * 0.1
    ros1 = NS(header=NS(stamp=NS(sec=2, nanosec=0)), q=q, dq=q * 2, tau_J=np.zeros(7), O_T_EE=_column_major(T))
    ros2 = NS(header=NS(stamp=NS(sec=2, nanosec=0)), q=list(q), dq=list(q * 2), tau_j=[0.0] * 7,
              o_t_ee=_column_major(T))
    for mt, msg in (("franka_msgs/FrankaState", ros1), ("franka_msgs/msg/FrankaState", ros2)):
        out = decode_lowdim(mt, msg)
        assert isinstance(out, RobotSample) and out.q is not None and out.dq is not None
        np.testing.assert_allclose(out.q, q)
        np.testing.assert_allclose(out.dq, q * 2)
        assert out.ee_pose is not None
        np.testing.assert_allclose(out.ee_pose, T)
    assert lowdim_kind("franka_msgs/msg/FrankaState") == "robot"
    zero = NS(q=q, dq=q, O_T_EE=[0.0] * 16)
    assert decode_lowdim("franka_msgs/msg/FrankaState", zero).ee_pose is None  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="homogeneous"):
        decode_lowdim("franka_msgs/msg/FrankaState", NS(q=q, dq=q, O_T_EE=list(T.reshape(-1))))  # row-major
    with pytest.raises(ValueError, match="expected 7"):
        decode_lowdim("franka_msgs/msg/FrankaState", NS(q=q[:6], dq=q, O_T_EE=_column_major(T)))


def test_franka_robot_state() -> None:
    pose = NS(position=NS(x=0.3, y=-0.1, z=0.5), orientation=NS(x=0.0, y=0.0, z=np.sqrt(0.5), w=np.sqrt(0.5)))
    msg = NS(measured_joint_state=NS(position=[0.1] * 7, velocity=[0.0] * 7), o_t_ee=NS(pose=pose))
    out = decode_lowdim("franka_msgs/msg/FrankaRobotState", msg)
    assert isinstance(out, RobotSample) and out.ee_pose is not None
    np.testing.assert_allclose(out.ee_pose, T, atol=1e-12)


def test_joint_twist_joy() -> None:
    js = decode_lowdim("sensor_msgs/msg/JointState", NS(name=["a", "b"], position=np.array([1.0, 2.0]),
                                                         velocity=np.array([]), effort=np.array([])))
    assert isinstance(js, JointSample) and js.names == ("a", "b") and js.velocity is None
    np.testing.assert_array_equal(js.position, [1.0, 2.0])
    with pytest.raises(ValueError, match="2 names but 1"):
        decode_lowdim("sensor_msgs/msg/JointState", NS(name=["a", "b"], position=[1.0], velocity=[]))
    tw = NS(linear=NS(x=1, y=2, z=3), angular=NS(x=4, y=5, z=6))
    for mt, msg in (("geometry_msgs/msg/Twist", tw), ("geometry_msgs/msg/TwistStamped", NS(header=None, twist=tw))):
        out = decode_lowdim(mt, msg)
        assert isinstance(out, TwistSample)
        np.testing.assert_array_equal(out.axes, [1, 2, 3, 4, 5, 6])
    joy = decode_lowdim("sensor_msgs/Joy", NS(axes=[0.5, -0.5], buttons=[1, 0]))
    assert isinstance(joy, JoySample) and joy.buttons.dtype == np.int32
    np.testing.assert_array_equal(joy.buttons, [1, 0])


def test_header_stamp() -> None:
    assert header_stamp_ns(NS(header=NS(stamp=NS(sec=3, nanosec=7)))) == 3_000_000_007
    assert header_stamp_ns(NS(header=NS(stamp=NS(sec=3, nsec=7)))) == 3_000_000_007
    assert header_stamp_ns(NS(header=NS(stamp=NS(sec=0, nanosec=0)))) is None  # unset by the driver
    assert header_stamp_ns(NS(linear=None)) is None  # spacenav Twist has no header
    assert header_stamp_ns(NS(header_ns=12)) == 12
    assert header_stamp_ns(NS(header_ns=None)) is None


def test_rosbags_objects() -> None:
    """The real classes rosbags deserialises into."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types: Any = ts.types
    stamp = types["builtin_interfaces/msg/Time"](sec=5, nanosec=1)
    hdr = types["std_msgs/msg/Header"](stamp=stamp, frame_id="x")
    img = types["sensor_msgs/msg/Image"](header=hdr, height=6, width=8, encoding="rgb8", is_bigendian=0, step=24,
                                         data=RGB.reshape(-1))
    raw = ts.serialize_cdr(img, "sensor_msgs/msg/Image")
    back = ts.deserialize_cdr(raw, "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(decode_image("sensor_msgs/msg/Image", back), RGB)
    assert header_stamp_ns(back) == 5_000_000_001
