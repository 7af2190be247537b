"""Low-dimensional messages -> numpy records: FrankaState, JointState, Twist(Stamped), Joy, Wrench(Stamped) and
the std_msgs MultiArrays.

Field names differ between ROS1 franka_ros (tau_J, O_T_EE) and ROS2 (lower case), so fields are looked up
under both spellings.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.decode.check import MessageError, get, integer, number, numeric_array, show
from tactool.decode.types import (
    ArraySample,
    JointSample,
    JoySample,
    PoseSample,
    RobotSample,
    TwistSample,
    WrenchSample,
)

F64 = npt.NDArray[np.float64]
INT32 = np.iinfo(np.int32)


def _field(msg: Any, *names: str) -> Any:
    for name in names:
        value = getattr(msg, name, None)
        if value is not None:
            return value
    return None


def _vector(value: Any, n: int | None, what: str) -> F64 | None:
    """A float64 copy of a numeric sequence (NaN/inf kept: ingest rejects non-finite joint positions with the
    message's place); None when the field is absent or empty."""
    if value is None:
        return None
    arr = numeric_array(value, what).astype(np.float64)
    if arr.size == 0:
        return None
    if n is not None and arr.size != n:
        raise MessageError(f"{what} has {arr.size} values, expected {n}")
    return arr


def _finite(t: F64, what: str) -> F64:
    if not np.all(np.isfinite(t)):
        raise MessageError(f"{what} has NaN/inf values")
    return t


def transform_from_column_major(value: Any, what: str = "O_T_EE") -> F64 | None:
    """libfranka stores 4x4 transforms column-major in 16 floats; an all-zero one means "not set"."""
    flat = _vector(value, 16, what)
    if flat is None or not flat.any():
        return None
    t = _finite(flat.reshape(4, 4).T.copy(), what)
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise MessageError(f"{what} is not a homogeneous transform in column-major order (last row {t[3]})")
    return t


def _quat_matrix(x: float, y: float, z: float, w: float) -> F64:
    """geometry_msgs/Quaternion (scalar-last, any length) -> 3x3 rotation; this formula rather than scipy's, as
    tactool.core.kinematics explains (the matrix goes on to rotation_from_matrix)."""
    n = x * x + y * y + z * z + w * w
    if not np.isfinite(n):
        raise MessageError(f"pose orientation quaternion ({x}, {y}, {z}, {w}) is not finite")
    if n < 1e-12:
        raise MessageError("pose orientation quaternion is zero")
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])


def _xyz(vec: Any, names: str, what: str) -> list[float]:
    return [number(get(vec, k, what), f"{what}.{k}") for k in names]


def pose_matrix(pose: Any, what: str = "pose") -> F64:
    """geometry_msgs/Pose -> 4x4."""
    p, o = get(pose, "position", what), get(pose, "orientation", what)
    t = np.eye(4)
    t[:3, :3] = _quat_matrix(*_xyz(o, "xyzw", f"{what}.orientation"))
    t[:3, 3] = _xyz(p, "xyz", f"{what}.position")
    return _finite(t, what)


def pose(msg: Any) -> PoseSample:
    """geometry_msgs/Pose."""
    return PoseSample(pose_matrix(msg, "Pose"))


def pose_stamped(msg: Any) -> PoseSample:
    """geometry_msgs/PoseStamped."""
    return PoseSample(pose_matrix(get(msg, "pose", "PoseStamped"), "PoseStamped.pose"))


def _wrench_values(w: Any, what: str) -> F64:
    """geometry_msgs/Wrench -> (6,) force then torque; NaN/inf kept (callers decide)."""
    force, torque = get(w, "force", what), get(w, "torque", what)
    return np.array([*_xyz(force, "xyz", f"{what}.force"), *_xyz(torque, "xyz", f"{what}.torque")],
                    dtype=np.float64)


def franka_state(msg: Any) -> RobotSample:
    return RobotSample(
        q=_vector(get(msg, "q", "FrankaState"), 7, "FrankaState.q"),
        dq=_vector(_field(msg, "dq"), 7, "FrankaState.dq"),
        ee_pose=transform_from_column_major(_field(msg, "O_T_EE", "o_t_ee")),
        tau=_vector(_field(msg, "tau_J", "tau_j"), 7, "FrankaState.tau_J"),
        wrench=_vector(_field(msg, "O_F_ext_hat_K", "o_f_ext_hat_k"), 6, "FrankaState.O_F_ext_hat_K"),
    )


def franka_robot_state(msg: Any) -> RobotSample:
    """franka_ros2's FrankaRobotState: joint state (effort = tau_J), end-effector pose and external wrench as
    nested standard messages."""
    joints = get(msg, "measured_joint_state", "FrankaRobotState")
    what = "FrankaRobotState.measured_joint_state"
    pose = _field(msg, "o_t_ee", "O_T_EE")
    wrench = _field(msg, "o_f_ext_hat_k", "O_F_ext_hat_K")
    return RobotSample(
        q=_vector(get(joints, "position", what), 7, f"{what}.position"),
        dq=_vector(getattr(joints, "velocity", None), 7, f"{what}.velocity"),
        ee_pose=None if pose is None else pose_matrix(getattr(pose, "pose", pose), "FrankaRobotState.o_t_ee"),
        tau=_vector(getattr(joints, "effort", None), 7, f"{what}.effort"),
        wrench=None if wrench is None else _wrench_values(getattr(wrench, "wrench", wrench),
                                                          "FrankaRobotState.o_f_ext_hat_k"),
    )


def _names(value: Any, what: str) -> tuple[str, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, list | tuple | np.ndarray):
        raise MessageError(f"{what} is {show(value)}, expected a list of names")
    if not all(isinstance(n, str) for n in value):  # numpy's str_ is a str
        raise MessageError(f"{what} holds non-text names")
    return tuple(str(n) for n in value)


def joint_state(msg: Any) -> JointSample:
    names = _names(get(msg, "name", "JointState"), "JointState.name")
    position = _vector(get(msg, "position", "JointState"), None, "JointState.position")
    if position is None:
        position = np.zeros(0)
    if names and position.size != len(names):
        raise MessageError(f"JointState has {len(names)} names but {position.size} positions")
    velocity = _vector(getattr(msg, "velocity", None), position.size, "JointState.velocity")
    effort = _vector(getattr(msg, "effort", None), None, "JointState.effort")
    if effort is not None and effort.size != position.size:
        raise MessageError(f"JointState.effort has {effort.size} values but JointState.position {position.size}")
    return JointSample(names=names, position=position, velocity=velocity, effort=effort)


def twist(msg: Any) -> TwistSample:
    t = getattr(msg, "twist", msg)  # TwistStamped wraps a Twist
    lin, ang = get(t, "linear", "Twist"), get(t, "angular", "Twist")
    axes = np.array([*_xyz(lin, "xyz", "Twist.linear"), *_xyz(ang, "xyz", "Twist.angular")], dtype=np.float64)
    # Nothing downstream checks these before they become actions, unlike joint positions.
    return TwistSample(axes=_finite(axes, "Twist"))


def joy(msg: Any) -> JoySample:
    axes = _finite(numeric_array(get(msg, "axes", "Joy"), "Joy.axes").astype(np.float64), "Joy.axes")
    buttons = numeric_array(get(msg, "buttons", "Joy"), "Joy.buttons")
    # int32 in the message definition: a fractional or out-of-range value would be silently cast.
    if buttons.size and (not np.all(np.isfinite(buttons)) or not np.all(buttons == np.round(buttons))
                         or buttons.min() < INT32.min or buttons.max() > INT32.max):
        raise MessageError(f"Joy.buttons holds values that are not int32 ({show(buttons.tolist())})")
    return JoySample(axes=axes, buttons=buttons.astype(np.int32))


def wrench(msg: Any) -> WrenchSample:
    """geometry_msgs/Wrench."""
    return WrenchSample(wrench=_finite(_wrench_values(msg, "Wrench"), "Wrench"))


def wrench_stamped(msg: Any) -> WrenchSample:
    w = _wrench_values(get(msg, "wrench", "WrenchStamped"), "WrenchStamped.wrench")
    return WrenchSample(wrench=_finite(w, "WrenchStamped.wrench"))


def _count(value: Any, what: str) -> int:
    n = integer(value, what)
    if n < 0:
        raise MessageError(f"{what} is {n}, expected a count")
    return n


def multi_array(msg: Any, what: str = "MultiArray") -> ArraySample:
    """std_msgs/*MultiArray: the values after layout.data_offset, shaped by layout.dim when the dim sizes
    account for exactly those values, else flat (publishers often leave the layout empty or stale)."""
    layout = get(msg, "layout", what)
    dims = get(layout, "dim", f"{what}.layout")
    if isinstance(dims, str | bytes) or not isinstance(dims, list | tuple):
        raise MessageError(f"{what}.layout.dim is {show(dims)}, expected a list of MultiArrayDimension")
    sizes = tuple(_count(get(d, "size", f"{what}.layout.dim[{i}]"), f"{what}.layout.dim[{i}].size")
                  for i, d in enumerate(dims))
    offset = _count(get(layout, "data_offset", f"{what}.layout"), f"{what}.layout.data_offset")
    data = numeric_array(get(msg, "data", what), f"{what}.data")
    if offset > data.size:
        raise MessageError(f"{what}.layout.data_offset {offset} is beyond the {data.size} values of {what}.data")
    flat = data[offset:].astype(np.float64)
    shape = sizes if sizes and math.prod(sizes) == flat.size else (flat.size,)
    return ArraySample(data=flat, shape=shape)
