"""The standard rig's topics and device constants, and one Record per message: what the recorder's
drivers emit and the synthetic generator produces, so both write the same logs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import HAND_D

F64 = npt.NDArray[np.float64]

TOPIC_THIRD = "/camera_third/color/image_raw"
TOPIC_WRIST = "/camera_wrist/color/image_raw"
TOPIC_TAC_L = "/xense/left/rectify"
TOPIC_TAC_R = "/xense/right/rectify"
TOPIC_FRANKA = "/franka_state_controller/franka_states"
TOPIC_JOINTS = "/franka_state_controller/joint_states"
TOPIC_GRIPPER = "/franka_gripper/joint_states"
TOPIC_TWIST = "/spacenav/twist"
TOPIC_JOY = "/spacenav/joy"
TOPIC_TASK = "/task"
COMPRESSED_SUFFIX = "/compressed"
JPEG_FORMAT = "rgb8; jpeg compressed bgr8"  # what realsense2_camera / image_transport write
JPEG_QUALITY = 90

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
SPACENAV_HZ = 62.5  # the puck's event rate while it is moved
SPACENAV_FULL_SCALE = 350.0  # axis resolution: raw counts at full deflection
SPACENAV_DEADBAND = 0.03
V_MAX, W_MAX = 0.15, 0.6  # teleop scaling: full deflection commands this ee speed [m/s, rad/s]


@dataclass(frozen=True)
class Record:
    """One message. `kind` says what `data` holds:
    image: (H, W, 3) uint8 in `encoding` order; jpeg: bytes; franka: FrankaSample; joints: Joints;
    twist: (6,) axes; joy: ((6,) axes, (2,) buttons); task: str;
    wrench: (6,) float64 fx fy fz tx ty tz (a WrenchStamped);
    array: float32 array of any shape (a Float32MultiArray, one layout dim per axis; it has no header, so
    header_ns, seq and frame_id are not written)."""

    topic: str
    kind: str
    log_ns: int
    header_ns: int
    seq: int
    frame_id: str
    data: Any
    encoding: str = ""


@dataclass(frozen=True)
class FrankaSample:
    q: F64
    dq: F64
    o_t_ee: F64  # (16,) column-major, as libfranka
    o_dp_ee: F64  # (6,) ee twist in the base frame
    tau_j: F64
    o_f_ext: F64  # (6,) external wrench estimate
    m_load: float
    time_s: float  # robot time


@dataclass(frozen=True)
class Joints:
    names: tuple[str, ...]
    position: F64
    velocity: F64
    effort: F64


# Static hand geometry published in FrankaState (column-major 4x4): flange -> hand TCP.
_F_T_EE = np.eye(4)
_F_T_EE[:3, :3] = np.array([[np.cos(-np.pi / 4), -np.sin(-np.pi / 4), 0.0],
                            [np.sin(-np.pi / 4), np.cos(-np.pi / 4), 0.0], [0.0, 0.0, 1.0]])
_F_T_EE[2, 3] = HAND_D
F_T_EE = _F_T_EE.flatten(order="F")
