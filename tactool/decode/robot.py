"""Low-dimensional messages -> numpy records: FrankaState, JointState, Twist(Stamped), Joy.

Field names differ between ROS1 franka_ros (tau_J, O_T_EE) and ROS2 (lower case), so fields are looked up
under both spellings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.decode.types import JointSample, JoySample, RobotSample, TwistSample

F64 = npt.NDArray[np.float64]


def _field(msg: Any, *names: str) -> Any:
    for name in names:
        value = getattr(msg, name, None)
        if value is not None:
            return value
    return None


def _vector(value: Any, n: int | None, what: str) -> F64 | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        return None
    if n is not None and arr.size != n:
        raise ValueError(f"{what} has {arr.size} values, expected {n}")
    return arr.copy()


def transform_from_column_major(value: Any, what: str = "O_T_EE") -> F64 | None:
    """libfranka stores 4x4 transforms column-major in 16 floats; an all-zero one means "not set"."""
    flat = _vector(value, 16, what)
    if flat is None or not flat.any():
        return None
    t = flat.reshape(4, 4).T.copy()
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{what} is not a homogeneous transform in column-major order (last row {t[3]})")
    return t


def _quat_matrix(x: float, y: float, z: float, w: float) -> F64:
    n = x * x + y * y + z * z + w * w
    if n < 1e-12:
        raise ValueError("pose orientation quaternion is zero")
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])


def pose_matrix(pose: Any) -> F64:
    """geometry_msgs/Pose -> 4x4."""
    p, o = pose.position, pose.orientation
    t = np.eye(4)
    t[:3, :3] = _quat_matrix(float(o.x), float(o.y), float(o.z), float(o.w))
    t[:3, 3] = [float(p.x), float(p.y), float(p.z)]
    return t


def franka_state(msg: Any) -> RobotSample:
    return RobotSample(
        q=_vector(msg.q, 7, "FrankaState.q"),
        dq=_vector(_field(msg, "dq"), 7, "FrankaState.dq"),
        ee_pose=transform_from_column_major(_field(msg, "O_T_EE", "o_t_ee")),
    )


def franka_robot_state(msg: Any) -> RobotSample:
    """franka_ros2's FrankaRobotState: joint state and end-effector pose as nested standard messages."""
    joints = msg.measured_joint_state
    pose = _field(msg, "o_t_ee", "O_T_EE")
    return RobotSample(
        q=_vector(joints.position, 7, "FrankaRobotState.measured_joint_state.position"),
        dq=_vector(joints.velocity, 7, "FrankaRobotState.measured_joint_state.velocity"),
        ee_pose=None if pose is None else pose_matrix(getattr(pose, "pose", pose)),
    )


def joint_state(msg: Any) -> JointSample:
    names = tuple(str(n) for n in msg.name)
    position = _vector(msg.position, None, "JointState.position")
    if position is None:
        position = np.zeros(0)
    if names and position.size != len(names):
        raise ValueError(f"JointState has {len(names)} names but {position.size} positions")
    velocity = _vector(msg.velocity, position.size, "JointState.velocity")
    return JointSample(names=names, position=position, velocity=velocity)


def twist(msg: Any) -> TwistSample:
    t = getattr(msg, "twist", msg)  # TwistStamped wraps a Twist
    lin, ang = t.linear, t.angular
    return TwistSample(axes=np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], dtype=np.float64))


def joy(msg: Any) -> JoySample:
    return JoySample(axes=np.asarray(msg.axes, dtype=np.float64).reshape(-1).copy(),
                     buttons=np.asarray(msg.buttons, dtype=np.int32).reshape(-1).copy())
