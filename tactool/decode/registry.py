"""One registry keyed by message type (ROS2 spelling; ROS1 "pkg/Name" is accepted too)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tactool.decode import image, robot
from tactool.decode.check import INT64_MAX, MessageError, get, integer, show
from tactool.decode.types import (
    ArraySample,
    ImageMeta,
    JointSample,
    JoySample,
    PoseSample,
    RobotSample,
    TwistSample,
    WrenchSample,
)

LowDim = RobotSample | JointSample | TwistSample | JoySample | WrenchSample | ArraySample | PoseSample
LowDimKind = Literal["robot", "joint", "twist", "joy", "wrench", "array", "pose"]

# tactool's own folder records (see tactool/sources/folder.py); decoded by duck typing so that decode does not
# depend on sources.
FOLDER_IMAGE = "tactool/ImageFile"


def _folder_meta(msg: Any) -> ImageMeta:
    meta = get(msg, "meta", FOLDER_IMAGE)
    if not isinstance(meta, ImageMeta):
        raise MessageError(f"{FOLDER_IMAGE}.meta is {show(meta)}, expected ImageMeta")
    if meta.width is not None and meta.height is not None:  # read from the file's header, as CompressedImage's
        image.check_side(meta.width, meta.height)
    return meta


def _folder_load(msg: Any) -> npt.NDArray[np.uint8]:
    load = get(msg, "load", FOLDER_IMAGE)
    if not callable(load):
        raise MessageError(f"{FOLDER_IMAGE}.load is {show(load)}, expected a method")
    out: npt.NDArray[np.uint8] = load()  # the folder source raises SourceError for unreadable files
    return out


def _own(cls: type[LowDim]) -> Callable[[Any], LowDim]:
    """tactool's own records pass through as they are; anything else under their name is a mix-up."""
    def check(msg: Any) -> LowDim:
        if not isinstance(msg, cls):
            raise MessageError(f"expected a {cls.__name__}, got {show(msg)}")
        return msg
    return check


_IMAGE_META: dict[str, Callable[[Any], ImageMeta]] = {
    "sensor_msgs/msg/Image": image.raw_meta,
    "sensor_msgs/msg/CompressedImage": image.compressed_meta,
    FOLDER_IMAGE: _folder_meta,
}
_IMAGE_DECODE: dict[str, Callable[[Any], npt.NDArray[np.uint8]]] = {
    "sensor_msgs/msg/Image": image.decode_raw,
    "sensor_msgs/msg/CompressedImage": image.decode_compressed,
    FOLDER_IMAGE: _folder_load,
}
_LOWDIM: dict[str, tuple[LowDimKind, Callable[[Any], LowDim]]] = {
    "franka_msgs/msg/FrankaState": ("robot", robot.franka_state),
    "franka_msgs/msg/FrankaRobotState": ("robot", robot.franka_robot_state),
    "sensor_msgs/msg/JointState": ("joint", robot.joint_state),
    "geometry_msgs/msg/Twist": ("twist", robot.twist),
    "geometry_msgs/msg/TwistStamped": ("twist", robot.twist),
    "sensor_msgs/msg/Joy": ("joy", robot.joy),
    "geometry_msgs/msg/Pose": ("pose", robot.pose),
    "geometry_msgs/msg/PoseStamped": ("pose", robot.pose_stamped),
    "geometry_msgs/msg/Wrench": ("wrench", robot.wrench),
    "geometry_msgs/msg/WrenchStamped": ("wrench", robot.wrench_stamped),
    **{f"std_msgs/msg/{name}": ("array", partial(robot.multi_array, what=name))
       for name in ("Float32MultiArray", "Float64MultiArray", "Int16MultiArray", "Int32MultiArray")},
    "tactool/RobotSample": ("robot", _own(RobotSample)),
    "tactool/JointSample": ("joint", _own(JointSample)),
    "tactool/TwistSample": ("twist", _own(TwistSample)),
    "tactool/JoySample": ("joy", _own(JoySample)),
    "tactool/WrenchSample": ("wrench", _own(WrenchSample)),
    "tactool/ArraySample": ("array", _own(ArraySample)),
    "tactool/PoseSample": ("pose", _own(PoseSample)),
}


def normalize_msgtype(msgtype: str) -> str:
    """"sensor_msgs/Image" -> "sensor_msgs/msg/Image"; ROS2 names and tactool's own pass through."""
    parts = msgtype.split("/")
    if len(parts) == 2 and parts[0] != "tactool":
        return f"{parts[0]}/msg/{parts[1]}"
    return msgtype


def is_image_type(msgtype: str) -> bool:
    return normalize_msgtype(msgtype) in _IMAGE_META


def lowdim_kind(msgtype: str) -> LowDimKind | None:
    entry = _LOWDIM.get(normalize_msgtype(msgtype))
    return entry[0] if entry else None


def supported_types() -> list[str]:
    return sorted({*_IMAGE_META, *_LOWDIM})


def _stamp_part(stamp: Any, *names: str) -> int:
    """The first of `names` that `stamp` has and that is set (ROS2 sec/nanosec, ROS1 secs/nsecs)."""
    for name in names:
        value = getattr(stamp, name, None)
        if value is not None and (not isinstance(value, int | np.integer) or value):
            return integer(value, f"header.stamp.{name}")
    return 0


def header_stamp_ns(msg: Any) -> int | None:
    """The message's own stamp in ns, or None when it has none or it is unset (0)."""
    if hasattr(msg, "header_ns"):
        value = msg.header_ns
        ns = 0 if value is None else integer(value, "header_ns")
    else:
        header = getattr(msg, "header", None)
        stamp = getattr(header, "stamp", None)
        if stamp is None:
            return None
        ns = _stamp_part(stamp, "sec", "secs") * 1_000_000_000 + _stamp_part(stamp, "nanosec", "nsec", "nsecs")
    if ns > INT64_MAX:  # timestamps are int64 nanoseconds from here on
        raise MessageError(f"header stamp {ns} ns is beyond the int64 range")
    return ns if ns > 0 else None


def _unsupported(msgtype: str, what: str) -> MessageError:
    return MessageError(f"no {what} decoder for message type {msgtype!r}; supported: {', '.join(supported_types())}")


def image_meta(msgtype: str, msg: Any) -> ImageMeta:
    fn = _IMAGE_META.get(normalize_msgtype(msgtype))
    if fn is None:
        raise _unsupported(msgtype, "image")
    return fn(msg)


def decode_image(msgtype: str, msg: Any) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB, C-contiguous. Raises MessageError naming what is wrong with the message."""
    fn = _IMAGE_DECODE.get(normalize_msgtype(msgtype))
    if fn is None:
        raise _unsupported(msgtype, "image")
    out = fn(msg)
    if not isinstance(out, np.ndarray):
        raise MessageError(f"{msgtype} decoded to {show(out)}, expected an image array")
    if out.dtype != np.uint8 or out.ndim != 3 or out.shape[2] != 3:
        raise MessageError(f"{msgtype} decoded to {out.dtype} {out.shape}, expected (H, W, 3) uint8")
    return out if out.flags.c_contiguous else np.ascontiguousarray(out)


def decode_lowdim(msgtype: str, msg: Any) -> LowDim:
    entry = _LOWDIM.get(normalize_msgtype(msgtype))
    if entry is None:
        raise _unsupported(msgtype, "low-dimensional")
    return entry[1](msg)
