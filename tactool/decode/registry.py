"""One registry keyed by message type (ROS2 spelling; ROS1 "pkg/Name" is accepted too)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tactool.decode import image, robot
from tactool.decode.types import ImageMeta, JointSample, JoySample, RobotSample, TwistSample

LowDim = RobotSample | JointSample | TwistSample | JoySample
LowDimKind = Literal["robot", "joint", "twist", "joy"]

# tactool's own folder records (see tactool/sources/folder.py); decoded by duck typing so that decode does not
# depend on sources.
FOLDER_IMAGE = "tactool/ImageFile"

_IMAGE_META: dict[str, Callable[[Any], ImageMeta]] = {
    "sensor_msgs/msg/Image": image.raw_meta,
    "sensor_msgs/msg/CompressedImage": image.compressed_meta,
    FOLDER_IMAGE: lambda m: m.meta,
}
_IMAGE_DECODE: dict[str, Callable[[Any], npt.NDArray[np.uint8]]] = {
    "sensor_msgs/msg/Image": image.decode_raw,
    "sensor_msgs/msg/CompressedImage": image.decode_compressed,
    FOLDER_IMAGE: lambda m: m.load(),
}
_LOWDIM: dict[str, tuple[LowDimKind, Callable[[Any], LowDim]]] = {
    "franka_msgs/msg/FrankaState": ("robot", robot.franka_state),
    "franka_msgs/msg/FrankaRobotState": ("robot", robot.franka_robot_state),
    "sensor_msgs/msg/JointState": ("joint", robot.joint_state),
    "geometry_msgs/msg/Twist": ("twist", robot.twist),
    "geometry_msgs/msg/TwistStamped": ("twist", robot.twist),
    "sensor_msgs/msg/Joy": ("joy", robot.joy),
    "tactool/RobotSample": ("robot", lambda m: m),
    "tactool/JointSample": ("joint", lambda m: m),
    "tactool/TwistSample": ("twist", lambda m: m),
    "tactool/JoySample": ("joy", lambda m: m),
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


def header_stamp_ns(msg: Any) -> int | None:
    """The message's own stamp in ns, or None when it has none or it is unset (0)."""
    if hasattr(msg, "header_ns"):
        value = msg.header_ns
        return int(value) if value else None
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    sec = int(getattr(stamp, "sec", 0) or getattr(stamp, "secs", 0) or 0)
    nsec = getattr(stamp, "nanosec", None)
    if nsec is None:
        nsec = getattr(stamp, "nsec", None)
    if nsec is None:
        nsec = getattr(stamp, "nsecs", 0)
    ns = sec * 1_000_000_000 + int(nsec or 0)
    return ns if ns > 0 else None


def _unsupported(msgtype: str, what: str) -> ValueError:
    return ValueError(f"no {what} decoder for message type {msgtype!r}; supported: {', '.join(supported_types())}")


def image_meta(msgtype: str, msg: Any) -> ImageMeta:
    fn = _IMAGE_META.get(normalize_msgtype(msgtype))
    if fn is None:
        raise _unsupported(msgtype, "image")
    return fn(msg)


def decode_image(msgtype: str, msg: Any) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB, C-contiguous. Raises ValueError naming what is wrong with the message."""
    fn = _IMAGE_DECODE.get(normalize_msgtype(msgtype))
    if fn is None:
        raise _unsupported(msgtype, "image")
    out = fn(msg)
    if out.dtype != np.uint8 or out.ndim != 3 or out.shape[2] != 3:
        raise ValueError(f"{msgtype} decoded to {out.dtype} {out.shape}, expected (H, W, 3) uint8")
    return out if out.flags.c_contiguous else np.ascontiguousarray(out)


def decode_lowdim(msgtype: str, msg: Any) -> LowDim:
    entry = _LOWDIM.get(normalize_msgtype(msgtype))
    if entry is None:
        raise _unsupported(msgtype, "low-dimensional")
    return entry[1](msg)
