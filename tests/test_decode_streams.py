"""The contact-rich streams (joint torques, wrenches, taxel arrays): Records written as ROS1 and ROS2 messages,
deserialised by rosbags and decoded back, as a log's reader does."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace as NS
from typing import Any

import numpy as np
import pytest

from tactool.decode import (
    ArraySample,
    JointSample,
    MessageError,
    RobotSample,
    WrenchSample,
    decode_lowdim,
    header_stamp_ns,
    lowdim_kind,
    supported_types,
)
from tactool.messages import ros as rosmsg
from tactool.messages.records import ARM_JOINTS, F_T_EE, FrankaSample, Joints, Record

ROS = pytest.mark.parametrize("ros", ["ros1", "ros2"])
RNG = np.random.default_rng(7)
HEADER_NS = 1_700_000_000_123_456_789


def record(kind: str, data: Any, topic: str = "/stream") -> Record:
    return Record(topic, kind, HEADER_NS + 1_000, HEADER_NS, 3, "base", data)


def raw(msgtype: str, msg: Any, ros: rosmsg.Ros) -> Any:
    store = rosmsg.typestore(ros)
    return store.serialize_ros1(msg, msgtype) if ros == "ros1" else store.serialize_cdr(msg, msgtype)


def back(msgtype: str, data: Any, ros: rosmsg.Ros) -> Any:
    """What a log reader gets: the wire bytes deserialised by rosbags."""
    store = rosmsg.typestore(ros)
    return store.deserialize_ros1(data, msgtype) if ros == "ros1" else store.deserialize_cdr(data, msgtype)


def roundtrip(rec: Record, ros: rosmsg.Ros) -> tuple[str, Any]:
    msgtype, data = rosmsg.serialize(rec, ros)
    return msgtype, back(msgtype, data, ros)


def rewritten(rec: Record, ros: rosmsg.Ros, **layout: Any) -> tuple[str, Any]:
    """A Float32MultiArray record with its layout fields replaced, through the wire format."""
    msgtype, msg = rosmsg.to_rosbags(rec, ros)
    msg = replace(msg, layout=replace(msg.layout, **layout))
    return msgtype, back(msgtype, raw(msgtype, msg, ros), ros)


@ROS
def test_wrench(ros: rosmsg.Ros) -> None:
    w = np.array([1.5, -2.25, -12.0, 0.125, -0.5, 0.03125])
    msgtype, msg = roundtrip(record("wrench", w), ros)
    assert msgtype == rosmsg.WRENCH == "geometry_msgs/msg/WrenchStamped"
    assert header_stamp_ns(msg) == HEADER_NS
    for spelling in (msgtype, "geometry_msgs/WrenchStamped"):
        out = decode_lowdim(spelling, msg)
        assert isinstance(out, WrenchSample) and out.wrench.dtype == np.float64
        np.testing.assert_array_equal(out.wrench, w)
    bare = decode_lowdim("geometry_msgs/msg/Wrench", msg.wrench)  # the unstamped message
    assert isinstance(bare, WrenchSample)
    np.testing.assert_array_equal(bare.wrench, w)
    assert header_stamp_ns(msg.wrench) is None


@ROS
def test_wrench_nan_is_refused(ros: rosmsg.Ros) -> None:
    msgtype, msg = roundtrip(record("wrench", np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0])), ros)
    with pytest.raises(MessageError, match="NaN/inf"):
        decode_lowdim(msgtype, msg)
    with pytest.raises(MessageError, match="NaN/inf"):
        decode_lowdim("geometry_msgs/msg/Wrench", msg.wrench)
    with pytest.raises(MessageError, match="no field 'wrench'"):
        decode_lowdim(msgtype, NS(header=None))


@ROS
@pytest.mark.parametrize("shape", [(4, 4), (2, 3, 4), (5,)])
def test_array_shapes(ros: rosmsg.Ros, shape: tuple[int, ...]) -> None:
    taxels = RNG.normal(size=shape).astype(np.float32)
    msgtype, msg = roundtrip(record("array", taxels, "/anyskin/field"), ros)
    assert msgtype == rosmsg.FLOAT32_ARRAY == "std_msgs/msg/Float32MultiArray"
    assert [d.label for d in msg.layout.dim] == [f"dim{i}" for i in range(len(shape))]
    assert [d.size for d in msg.layout.dim] == list(shape)
    assert [d.stride for d in msg.layout.dim] == [int(np.prod(shape[i:])) for i in range(len(shape))]
    assert header_stamp_ns(msg) is None  # the message type has no header
    out = decode_lowdim("std_msgs/Float32MultiArray", msg)
    assert isinstance(out, ArraySample) and out.shape == shape
    assert out.data.dtype == np.float64 and out.data.shape == (taxels.size,)
    np.testing.assert_array_equal(out.data.reshape(out.shape), taxels)


@ROS
def test_array_data_offset(ros: rosmsg.Ros) -> None:
    taxels = np.arange(16, dtype=np.float32).reshape(4, 4)
    rec = record("array", np.concatenate([[-1.0, -1.0], taxels.reshape(-1)]).astype(np.float32))
    dims = rosmsg.to_rosbags(record("array", taxels), ros)[1].layout.dim
    msgtype, msg = rewritten(rec, ros, dim=dims, data_offset=2)
    out = decode_lowdim(msgtype, msg)
    assert isinstance(out, ArraySample) and out.shape == (4, 4)
    np.testing.assert_array_equal(out.data.reshape(4, 4), taxels)
    msgtype, msg = rewritten(rec, ros, dim=[], data_offset=2)  # no dims: the values after the offset, flat
    out = decode_lowdim(msgtype, msg)
    assert isinstance(out, ArraySample) and out.shape == (16,)
    msgtype, msg = rewritten(rec, ros, dim=dims, data_offset=19)
    with pytest.raises(MessageError, match="data_offset 19 is beyond the 18 values"):
        decode_lowdim(msgtype, msg)


@ROS
def test_array_layout_that_does_not_fit_is_flat(ros: rosmsg.Ros) -> None:
    data = RNG.normal(size=16).astype(np.float32)
    dims = rosmsg.to_rosbags(record("array", np.zeros((3, 3), np.float32)), ros)[1].layout.dim
    msgtype, msg = rewritten(record("array", data), ros, dim=dims)
    out = decode_lowdim(msgtype, msg)
    assert isinstance(out, ArraySample) and out.shape == (16,)
    np.testing.assert_array_equal(out.data, data)


@ROS
@pytest.mark.parametrize(("name", "dtype"), [("Float64MultiArray", np.float64), ("Int16MultiArray", np.int16),
                                             ("Int32MultiArray", np.int32)])
def test_other_multi_arrays(ros: rosmsg.Ros, name: str, dtype: type) -> None:
    t = rosmsg.typestore(ros).types
    dim = t["std_msgs/msg/MultiArrayDimension"]
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[dim(label="row", size=2, stride=6),
                                                     dim(label="col", size=3, stride=3)], data_offset=0)
    msgtype = f"std_msgs/msg/{name}"
    values: np.ndarray = np.array([[1, -2, 3], [400, -500, 600]], dtype=dtype)
    msg = back(msgtype, raw(msgtype, t[msgtype](layout=layout, data=values.reshape(-1)), ros), ros)
    assert lowdim_kind(msgtype) == "array"
    out = decode_lowdim(msgtype, msg)
    assert isinstance(out, ArraySample) and out.shape == (2, 3) and out.data.dtype == np.float64
    np.testing.assert_array_equal(out.data.reshape(2, 3), values)


def test_malformed_layout() -> None:
    with pytest.raises(MessageError, match=r"Float32MultiArray.layout.dim\[0\].size is -4"):
        decode_lowdim("std_msgs/msg/Float32MultiArray",
                      NS(layout=NS(dim=[NS(size=-4)], data_offset=0), data=[0.0] * 16))
    with pytest.raises(MessageError, match="expected a list of MultiArrayDimension"):
        decode_lowdim("std_msgs/msg/Float32MultiArray", NS(layout=NS(dim="4x4", data_offset=0), data=[0.0]))
    with pytest.raises(MessageError, match="has no field 'layout'"):
        decode_lowdim("std_msgs/msg/Float32MultiArray", NS(data=[0.0]))


@ROS
def test_joint_state_effort(ros: rosmsg.Ros) -> None:
    q, dq, tau = RNG.normal(size=7), RNG.normal(size=7), RNG.normal(size=7) * 10
    msgtype, msg = roundtrip(record("joints", Joints(ARM_JOINTS, q, dq, tau)), ros)
    out = decode_lowdim(msgtype, msg)
    assert isinstance(out, JointSample) and out.effort is not None and out.velocity is not None
    np.testing.assert_array_equal(out.effort, tau)
    np.testing.assert_array_equal(out.position, q)
    msgtype, msg = roundtrip(record("joints", Joints(ARM_JOINTS, q, dq, np.zeros(0))), ros)
    none = decode_lowdim(msgtype, msg)
    assert isinstance(none, JointSample) and none.effort is None  # not published


@ROS
def test_joint_state_effort_of_wrong_length(ros: rosmsg.Ros) -> None:
    names = ("a", "b")
    msgtype, msg = roundtrip(record("joints", Joints(names, np.ones(2), np.zeros(2), np.ones(3))), ros)
    with pytest.raises(MessageError, match=r"JointState.effort has 3 values but JointState.position 2"):
        decode_lowdim(msgtype, msg)


def franka_sample() -> FrankaSample:
    return FrankaSample(q=RNG.uniform(-1, 1, 7), dq=RNG.normal(size=7) * 0.1, o_t_ee=F_T_EE,
                        o_dp_ee=np.zeros(6), tau_j=RNG.normal(size=7) * 5,
                        o_f_ext=np.array([0.5, -0.25, -8.0, 0.1, 0.2, -0.3]), m_load=0.0, time_s=12.5)


@ROS
def test_franka_state_torques_and_wrench(ros: rosmsg.Ros) -> None:
    fs = franka_sample()
    msgtype, msg = roundtrip(record("franka", fs, "/franka_state_controller/franka_states"), ros)
    for spelling in (msgtype, "franka_msgs/FrankaState"):
        out = decode_lowdim(spelling, msg)
        assert isinstance(out, RobotSample) and out.tau is not None and out.wrench is not None
        assert out.tau.dtype == out.wrench.dtype == np.float64
        np.testing.assert_array_equal(out.tau, fs.tau_j)
        np.testing.assert_array_equal(out.wrench, fs.o_f_ext)
        assert out.q is not None
        np.testing.assert_array_equal(out.q, fs.q)


def test_franka_state_without_torques() -> None:
    out = decode_lowdim("franka_msgs/msg/FrankaState", NS(q=np.zeros(7), dq=np.zeros(7), O_T_EE=[0.0] * 16))
    assert isinstance(out, RobotSample) and out.tau is None and out.wrench is None
    with pytest.raises(MessageError, match="O_F_ext_hat_K has 3 values, expected 6"):
        decode_lowdim("franka_msgs/msg/FrankaState", NS(q=np.zeros(7), O_F_ext_hat_K=[0.0] * 3))


@ROS
def test_franka_robot_state(ros: rosmsg.Ros) -> None:
    """franka_ros2's FrankaRobotState nests a JointState (effort = tau_J) and a WrenchStamped (o_f_ext_hat_k);
    tactool ships no definition of it, so it is assembled here from the real nested messages."""
    fs = franka_sample()
    _, joints = roundtrip(record("joints", Joints(ARM_JOINTS, fs.q, fs.dq, fs.tau_j)), ros)
    _, wrench = roundtrip(record("wrench", fs.o_f_ext), ros)
    out = decode_lowdim("franka_msgs/msg/FrankaRobotState", NS(measured_joint_state=joints, o_f_ext_hat_k=wrench))
    assert isinstance(out, RobotSample) and out.tau is not None and out.wrench is not None
    np.testing.assert_array_equal(out.tau, fs.tau_j)
    np.testing.assert_array_equal(out.wrench, fs.o_f_ext)
    bare = decode_lowdim("franka_msgs/msg/FrankaRobotState", NS(measured_joint_state=NS(position=list(fs.q))))
    assert isinstance(bare, RobotSample) and bare.tau is None and bare.wrench is None


def test_kinds_and_own_records() -> None:
    for msgtype in ("geometry_msgs/WrenchStamped", "geometry_msgs/Wrench", "geometry_msgs/msg/WrenchStamped",
                    "tactool/WrenchSample"):
        assert lowdim_kind(msgtype) == "wrench", msgtype
    for msgtype in ("std_msgs/Float32MultiArray", "std_msgs/Float64MultiArray", "std_msgs/msg/Int16MultiArray",
                    "tactool/ArraySample"):
        assert lowdim_kind(msgtype) == "array", msgtype
    assert {"geometry_msgs/msg/WrenchStamped", "std_msgs/msg/Float32MultiArray", "tactool/WrenchSample",
            "tactool/ArraySample"} <= set(supported_types())
    w = WrenchSample(wrench=np.zeros(6))
    a = ArraySample(data=np.zeros(4), shape=(2, 2))
    assert decode_lowdim("tactool/WrenchSample", w) is w
    assert decode_lowdim("tactool/ArraySample", a) is a
    with pytest.raises(MessageError, match="ArraySample, got WrenchSample"):
        decode_lowdim("tactool/ArraySample", w)


def test_existing_constructors_keep_working() -> None:
    r = RobotSample(q=None, dq=None, ee_pose=None)
    j = JointSample(names=(), position=np.zeros(0))
    assert r.tau is None and r.wrench is None and j.effort is None
