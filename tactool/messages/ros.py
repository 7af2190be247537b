"""Records -> ROS messages: rosbags message objects of the ROS1 (Noetic) or ROS2 (Humble) typestore.

The FrankaState field values are built once under the ROS1 (franka_ros) names; the ROS2 definition has the
same fields in lower case, so ROS2 messages use the lower-cased names.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any, Literal

import numpy as np

from tactool.decode.msgdefs import custom_types
from tactool.messages.records import (
    COMPRESSED_SUFFIX,
    F_T_EE,
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOINTS,
    TOPIC_JOY,
    TOPIC_TAC_L,
    TOPIC_TAC_R,
    TOPIC_TASK,
    TOPIC_THIRD,
    TOPIC_TWIST,
    TOPIC_WRIST,
    FrankaSample,
    Joints,
    Record,
)

Ros = Literal["ros1", "ros2"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
FRANKA = "franka_msgs/msg/FrankaState"
JOINT_STATE = "sensor_msgs/msg/JointState"
TWIST = "geometry_msgs/msg/Twist"
JOY = "sensor_msgs/msg/Joy"
STRING = "std_msgs/msg/String"
WRENCH = "geometry_msgs/msg/WrenchStamped"
FLOAT32_ARRAY = "std_msgs/msg/Float32MultiArray"


def topic_types(compressed: bool) -> dict[str, str]:
    """Topic -> ROS2-style message type of every topic a synthetic log has."""
    cam = COMPRESSED if compressed else IMAGE
    sfx = COMPRESSED_SUFFIX if compressed else ""
    return {TOPIC_THIRD + sfx: cam, TOPIC_WRIST + sfx: cam, TOPIC_TAC_L: IMAGE, TOPIC_TAC_R: IMAGE,
            TOPIC_FRANKA: FRANKA, TOPIC_JOINTS: JOINT_STATE, TOPIC_GRIPPER: JOINT_STATE, TOPIC_TWIST: TWIST,
            TOPIC_JOY: JOY, TOPIC_TASK: STRING}


@cache
def typestore(ros: Ros) -> Any:
    """rosbags typestore (Noetic or Humble) with tactool's franka_msgs registered."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == "ros1" else Stores.ROS2_HUMBLE)
    store.register(custom_types(ros))
    return store


@cache
def msgdef_ros2(msgtype: str) -> str:
    """ROS2 .msg text with its dependent types appended (`===...` / `MSG: pkg/Name`), as MCAP's ros2msg
    schema encoding wants."""
    text, _ = typestore("ros2").generate_msgdef(msgtype, ros_version=2)
    return str(text)


_IDENTITY = np.eye(4).flatten()


def _franka_fields(f: FrankaSample) -> dict[str, Any]:
    """FrankaState fields under the ROS1 names (without header and the Errors sub-messages)."""
    z6, z7 = np.zeros(6), np.zeros(7)
    in_contact = 1.0 if f.o_f_ext[2] < -2.0 else 0.0
    elbow = np.array([f.q[2], -1.0])
    v = f.o_dp_ee
    i_ee = np.array([0.001, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.0017])
    return {
        "cartesian_collision": z6, "cartesian_contact": np.array([0, 0, in_contact, 0, 0, 0], float),
        "q": f.q, "q_d": f.q, "dq": f.dq, "dq_d": f.dq, "ddq_d": z7, "theta": f.q, "dtheta": f.dq,
        "tau_J": f.tau_j, "dtau_J": z7, "tau_J_d": z7, "K_F_ext_hat_K": f.o_f_ext, "elbow": elbow,
        "elbow_d": elbow, "elbow_c": elbow, "delbow_c": np.zeros(2), "ddelbow_c": np.zeros(2),
        "joint_collision": z7, "joint_contact": z7, "O_F_ext_hat_K": f.o_f_ext, "O_dP_EE_d": v,
        "O_ddP_O": np.array([0.0, 0.0, -9.81]), "O_dP_EE_c": v, "O_ddP_EE_c": z6,
        "tau_ext_hat_filtered": z7, "m_ee": 0.73, "F_x_Cee": np.array([-0.01, 0.0, 0.03]), "I_ee": i_ee,
        "m_load": f.m_load, "F_x_Cload": np.zeros(3), "I_load": np.zeros(9), "m_total": 0.73 + f.m_load,
        "F_x_Ctotal": np.array([-0.01, 0.0, 0.03]), "I_total": i_ee, "O_T_EE": f.o_t_ee, "O_T_EE_d": f.o_t_ee,
        "O_T_EE_c": f.o_t_ee, "F_T_EE": F_T_EE, "F_T_NE": F_T_EE, "NE_T_EE": _IDENTITY, "EE_T_K": _IDENTITY,
        "time": f.time_s, "control_command_success_rate": 1.0, "robot_mode": 2,
    }


@cache
def _error_names() -> tuple[str, ...]:
    return tuple(typestore("ros2").types["franka_msgs/msg/Errors"].__dataclass_fields__)[:-1]


def _fields(rec: Record, ros: Ros) -> tuple[str, dict[str, Any]]:
    """(msgtype, fields) of a record, header excluded; arrays stay numpy."""
    d = rec.data
    if rec.kind == "image":
        h, w = d.shape[:2]
        return IMAGE, {"height": h, "width": w, "encoding": rec.encoding, "is_bigendian": 0, "step": w * 3,
                       "data": d.reshape(-1)}
    if rec.kind == "jpeg":
        return COMPRESSED, {"format": rec.encoding, "data": np.frombuffer(d, np.uint8)}
    if rec.kind == "franka":
        fields = _franka_fields(d)
        if ros == "ros2":
            fields = {k.lower(): v for k, v in fields.items()}
        return FRANKA, fields
    if rec.kind == "joints":
        j: Joints = d
        return JOINT_STATE, {"name": list(j.names), "position": j.position, "velocity": j.velocity,
                             "effort": j.effort}
    if rec.kind == "twist":
        return TWIST, {"linear": d[:3], "angular": d[3:]}
    if rec.kind == "joy":
        return JOY, {"axes": d[0].astype(np.float32), "buttons": d[1].astype(np.int32)}
    if rec.kind == "task":
        return STRING, {"data": d}
    if rec.kind == "wrench":
        w = np.asarray(d, np.float64)
        if w.shape != (6,):
            raise ValueError(f"wrench record holds shape {w.shape}, expected (6,)")
        return WRENCH, {"force": w[:3], "torque": w[3:]}
    if rec.kind == "array":
        a = np.asarray(d, np.float32)
        # MultiArrayLayout.msg's convention: dim[i].stride = prod(size[i:]), so dim[0].stride is the total.
        dims = [(f"dim{i}", n, math.prod(a.shape[i:])) for i, n in enumerate(a.shape)]
        return FLOAT32_ARRAY, {"dim": dims, "data": np.ascontiguousarray(a).reshape(-1)}
    raise ValueError(f"unknown record kind {rec.kind!r}")


def to_rosbags(rec: Record, ros: Ros) -> tuple[str, Any]:
    """(msgtype, rosbags message object) for `typestore(ros)`."""
    store = typestore(ros)
    msgtype, fields = _fields(rec, ros)
    t = store.types
    if rec.kind == "twist":
        vec = t["geometry_msgs/msg/Vector3"]
        return msgtype, t[TWIST](linear=vec(*map(float, fields["linear"])),
                                 angular=vec(*map(float, fields["angular"])))
    if rec.kind == "array":
        dim = t["std_msgs/msg/MultiArrayDimension"]
        layout = t["std_msgs/msg/MultiArrayLayout"](dim=[dim(label=lb, size=n, stride=st)
                                                         for lb, n, st in fields["dim"]], data_offset=0)
        return msgtype, t[msgtype](layout=layout, data=fields["data"])
    if rec.kind == "wrench":
        vec = t["geometry_msgs/msg/Vector3"]
        fields = {"wrench": t["geometry_msgs/msg/Wrench"](force=vec(*map(float, fields["force"])),
                                                          torque=vec(*map(float, fields["torque"])))}
    if rec.kind == "franka":
        err = t["franka_msgs/msg/Errors"](**dict.fromkeys(_error_names(), False))
        fields = {**fields, "current_errors": err, "last_motion_errors": err}
    if rec.kind != "task":
        stamp = t["builtin_interfaces/msg/Time"](sec=rec.header_ns // 1_000_000_000,
                                                 nanosec=rec.header_ns % 1_000_000_000)
        hdr = (t["std_msgs/msg/Header"](seq=rec.seq, stamp=stamp, frame_id=rec.frame_id) if ros == "ros1"
               else t["std_msgs/msg/Header"](stamp=stamp, frame_id=rec.frame_id))
        fields = {"header": hdr, **fields}
    return msgtype, t[msgtype](**fields)


def serialize(rec: Record, ros: Ros) -> tuple[str, Any]:
    """(msgtype, serialized bytes as a uint8 array) in ROS1 or CDR wire format."""
    msgtype, msg = to_rosbags(rec, ros)
    store = typestore(ros)
    return msgtype, store.serialize_ros1(msg, msgtype) if ros == "ros1" else store.serialize_cdr(msg, msgtype)
