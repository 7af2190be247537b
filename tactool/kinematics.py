"""Franka Panda forward kinematics (Craig's modified DH parameters from Franka's documentation) and small
rotation helpers. Used to derive the end-effector pose when a log carries joint positions only."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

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


def rotvec_from_matrix(r: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Axis-angle vector of a 3x3 rotation matrix (angle in [0, pi])."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:
        # Near pi the skew part vanishes: take the axis from the diagonal.
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        i = int(np.argmax(axis))
        for j in range(3):
            if j != i and r[i, j] + r[j, i] < 0:
                axis[j] = -axis[j]
        return axis / np.linalg.norm(axis) * angle
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * np.sin(angle))
    return w * angle


def matrix_from_rotvec(v: npt.ArrayLike) -> npt.NDArray[np.float64]:
    w = np.asarray(v, dtype=np.float64)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def pose_vector(t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """4x4 transform -> (6,) xyz + rotation vector."""
    return np.concatenate([t[:3, 3], rotvec_from_matrix(t[:3, :3])])
