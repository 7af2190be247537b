"""Franka Panda forward kinematics (Craig's modified DH parameters from Franka's documentation), used to derive
the end-effector pose when a log carries joint positions only, and the two rotation conversions that are not
scipy's.

Rotation maths in tactool is scipy's `Rotation`, with one quaternion convention: scalar-last (x, y, z, w), as
ROS's geometry_msgs/Quaternion, panda-py and scipy order them. Rotation vectors are axis * angle [rad];
matrices are 3x3 (or the rotation block of a 4x4 transform).

A dataset stores the end-effector rotation vector as float32. `rotation_from_matrix` takes each quaternion
magnitude from the matrix diagonal, which is ill-conditioned where a component is near 0: a change in the
last bits of a matrix moves a small rotation-vector component by up to ~1e-10, enough to change its float32
value. So the matrices it reads come from exact formulas (`matrix_from_rotvec` here, the pose decoders of
tactool/decode/robot.py and tactool/sources/hdf5.py) rather than scipy's, and a log converts to the same
float32 values bit for bit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

# (a, d, alpha) per joint, modified DH; the flange adds d = 0.107 and the Franka hand 0.1034 with a -45 deg yaw.
_DH = np.array([
    [0.0, 0.333, 0.0],
    [0.0, 0.0, -np.pi / 2],
    [0.0, 0.316, np.pi / 2],
    [0.0825, 0.0, np.pi / 2],
    [-0.0825, 0.384, -np.pi / 2],
    [0.0, 0.0, np.pi / 2],
    [0.088, 0.0, np.pi / 2],
])
FLANGE_D = 0.107
HAND_D = 0.1034

Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


def _mdh(a: float, d: float, alpha: float, theta: float) -> npt.NDArray[np.float64]:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ])


def panda_fk(q: npt.ArrayLike, *, hand: bool = True) -> npt.NDArray[np.float64]:
    """Base -> end-effector transform (4x4) for 7 joint angles; the hand's TCP when `hand`, else the flange."""
    qa = np.asarray(q, dtype=np.float64)
    if qa.shape != (7,):
        raise ValueError(f"Panda FK needs 7 joint angles, got shape {qa.shape}")
    t = np.eye(4)
    for (a, d, alpha), theta in zip(_DH, qa, strict=True):
        t = t @ _mdh(a, d, alpha, theta)
    t = t @ _mdh(0.0, FLANGE_D, 0.0, 0.0)
    if hand:
        t = t @ _mdh(0.0, HAND_D, 0.0, -np.pi / 4)
    return t


def matrix_from_rotvec(v: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Rotation vector -> 3x3 matrix by Rodrigues' formula; not scipy's, which goes through a quaternion and
    differs in the last bits (see the module's docstring)."""
    w = np.asarray(v, dtype=np.float64)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def pose_vector(t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """4x4 transform -> (6,) xyz + rotation vector."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([t[:3, 3], Rotation.from_matrix(t[:3, :3]).as_rotvec()])


def rotation_from_matrix(r: npt.NDArray[np.float64]) -> Rotation:
    """(N, 3, 3) rotation matrices -> N rotations.

    Not Rotation.from_matrix (Shepperd's method, exact to rounding): here each quaternion magnitude comes from
    the diagonal, off by up to ~1e-8 where a component is near 0, and the float32 rotation vectors a dataset
    stores depend on this formula to the last bit."""
    from scipy.spatial.transform import Rotation

    d0, d1, d2 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    w = np.sqrt(np.maximum(0.0, 1.0 + d0 + d1 + d2)) / 2.0
    x = np.copysign(np.sqrt(np.maximum(0.0, 1.0 + d0 - d1 - d2)) / 2.0, r[:, 2, 1] - r[:, 1, 2])
    y = np.copysign(np.sqrt(np.maximum(0.0, 1.0 - d0 + d1 - d2)) / 2.0, r[:, 0, 2] - r[:, 2, 0])
    z = np.copysign(np.sqrt(np.maximum(0.0, 1.0 - d0 - d1 + d2)) / 2.0, r[:, 1, 0] - r[:, 0, 1])
    return Rotation.from_quat(np.stack([x, y, z, w], axis=1))  # normalised by scipy
