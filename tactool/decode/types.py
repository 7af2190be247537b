"""What decoders produce: plain numpy records, independent of the container they came from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class ImageMeta:
    """Cheap facts about an image message, read without decoding its pixels (pass 1 of conversion)."""

    width: int | None  # None for compressed images (known only after decoding)
    height: int | None
    encoding: str  # "rgb8", "bgr8", ..., or "jpeg" / "png" for CompressedImage


@dataclass(frozen=True)
class RobotSample:
    """One robot state message. Arrays are float64; missing parts are None."""

    q: npt.NDArray[np.float64] | None  # (7,) joint positions [rad]
    dq: npt.NDArray[np.float64] | None  # (7,) joint velocities
    ee_pose: npt.NDArray[np.float64] | None  # (4, 4) base->end-effector transform (row-major numpy matrix)
    gripper_width: float | None = None
    tau: npt.NDArray[np.float64] | None = None  # (7,) measured joint torques [Nm]
    wrench: npt.NDArray[np.float64] | None = None  # (6,) external wrench estimate, base frame: fx fy fz tx ty tz


@dataclass(frozen=True)
class JointSample:
    names: tuple[str, ...]
    position: npt.NDArray[np.float64]
    velocity: npt.NDArray[np.float64] | None = None
    effort: npt.NDArray[np.float64] | None = None  # same length as position


@dataclass(frozen=True)
class TwistSample:
    """SpaceMouse axes: linear xyz then angular xyz."""

    axes: npt.NDArray[np.float64]  # (6,)


@dataclass(frozen=True)
class JoySample:
    axes: npt.NDArray[np.float64]
    buttons: npt.NDArray[np.int32]


@dataclass(frozen=True)
class WrenchSample:
    """Force xyz then torque xyz."""

    wrench: npt.NDArray[np.float64]  # (6,)


@dataclass(frozen=True)
class ArraySample:
    """A MultiArray's values, flat, with the shape its layout gives (taxel grids, magnetometer skins)."""

    data: npt.NDArray[np.float64]  # (n,), n = prod(shape)
    shape: tuple[int, ...]


@dataclass(frozen=True)
class PoseSample:
    """geometry_msgs/Pose(Stamped): a pose, e.g. a commanded end-effector target."""

    pose: npt.NDArray[np.float64]  # (4, 4) transform
