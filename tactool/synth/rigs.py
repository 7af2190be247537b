"""The rigs the synthetic writer can make: which devices a config has, their topics and message types, and
the joint motion of the arms other than the standard Panda.

Topics (ROS2 type names; cameras get `/compressed` and CompressedImage when compressed):

    cameras      third_person /camera_third/color/image_raw, wrist /camera_wrist/color/image_raw,
                 side /camera_side/color/image_raw, top /camera_top/color/image_raw (sensor_msgs/Image);
                 bimanual: third_person, left_wrist /left_wrist/color/image_raw, right_wrist
                 /right_wrist/color/image_raw, side
    tactile      left, right, thumb: /xense/<name>/rectify (sensor_msgs/Image bgr8); tactile_type "taxel":
                 /anyskin/<name>/data (std_msgs/Float32MultiArray, (4, 4, 3) float32, no header)
    ft_hz        /ft_sensor/wrench (geometry_msgs/WrenchStamped, frame_id ft_sensor)
    panda        the standard rig's FrankaState, joint states, gripper and SpaceMouse topics
    arm6         /joint_states (6 joints), /joint_target, /gripper/joint_states (sensor_msgs/JointState)
    bimanual     /left_arm/joint_states, /right_arm/joint_states, /left_arm/joint_target,
                 /right_arm/joint_target (sensor_msgs/JointState, 7 arm joints and 2 fingers each)
    /task        std_msgs/String, every rig

Each stream draws from its own generator `_rng(script, key)`; the keys below 20 are the standard rig's and
the others' keys are their own, so adding a device changes no other stream's content.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tactool.core.kinematics import Q_HOME, panda_fk
from tactool.messages import ros
from tactool.messages.records import (
    COMPRESSED_SUFFIX,
    TOPIC_FRANKA,
    TOPIC_GRIPPER,
    TOPIC_JOINTS,
    TOPIC_JOY,
    TOPIC_TASK,
    TOPIC_THIRD,
    TOPIC_TWIST,
    TOPIC_WRIST,
)
from tactool.synth.config import RIG_DEFAULTS, SynthConfig
from tactool.synth.trajectory import Script

F64 = npt.NDArray[np.float64]

TOPIC_FT = "/ft_sensor/wrench"
FT_FRAME = "ft_sensor"
TOPIC_ARM6 = "/joint_states"
TOPIC_ARM6_TARGET = "/joint_target"
TOPIC_ARM6_GRIPPER = "/gripper/joint_states"
ARM6_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint")
ARM6_GRIPPER_JOINTS = ("gripper_finger_joint",)
ARM6_CAMERAS, ARM6_CAMERA_HZ = 1, 10.0  # arm6's own defaults (its camera is always compressed)
BIMANUAL_CAMERAS = 3
ARMS = ("left", "right")  # bimanual


def arm_topic(side: str) -> str:
    return f"/{side}_arm/joint_states"


def arm_target_topic(side: str) -> str:
    return f"/{side}_arm/joint_target"


def arm_joints(side: str) -> tuple[str, ...]:
    """A bimanual arm's JointState names: its 7 joints and its 2 fingers."""
    return (*(f"{side}_panda_joint{i}" for i in range(1, 8)), f"{side}_panda_finger_joint1",
            f"{side}_panda_finger_joint2")


def tactile_topic(name: str, taxel: bool) -> str:
    return f"/anyskin/{name}/data" if taxel else f"/xense/{name}/rectify"


@dataclass(frozen=True)
class Camera:
    name: str  # the view: third_person, wrist, side, top, left_wrist, right_wrist
    topic: str  # the raw image topic (`/compressed` is added when compressed)
    frame_id: str
    times_key: int  # generator of its capture times


@dataclass(frozen=True)
class Tactile:
    name: str  # left, right, thumb
    topic: str
    frame_id: str  # of its image headers ("" for a taxel skin, whose messages have no header)
    render_key: int  # generator of its content
    times_key: int  # generator of its capture times


_CAMERAS: dict[str, Camera] = {c.name: c for c in (
    Camera("third_person", TOPIC_THIRD, "camera_third_color_optical_frame", 10),
    Camera("wrist", TOPIC_WRIST, "camera_wrist_color_optical_frame", 11),
    Camera("side", "/camera_side/color/image_raw", "camera_side_color_optical_frame", 22),
    Camera("top", "/camera_top/color/image_raw", "camera_top_color_optical_frame", 23),
    Camera("left_wrist", "/left_wrist/color/image_raw", "left_wrist_color_optical_frame", 45),
    Camera("right_wrist", "/right_wrist/color/image_raw", "right_wrist_color_optical_frame", 46),
)}
CAMERA_ORDER: dict[str, tuple[str, ...]] = {"panda": ("third_person", "wrist", "side", "top"),
                                            "arm6": ("wrist", "third_person", "side", "top"),
                                            "bimanual": ("third_person", "left_wrist", "right_wrist", "side")}
VIEW_KEYS = {"side": 20, "top": 21}  # generators of the further fixed cameras' poses
# name -> (image content, image times, taxel content, taxel times)
_TACTILE_KEYS = {"left": (3, 12, 26, 29), "right": (4, 13, 27, 30), "thumb": (24, 25, 28, 31)}
FT_KEYS = (32, 33)  # times, noise
ARM6_KEYS = (34, 35, 36, 37)  # joint states times, their noise, target times, gripper times
# side -> (joint states times, their noise, target times)
BIMANUAL_KEYS = {"left": (38, 39, 42), "right": (40, 41, 43)}
RIGHT_ARM_KEY = 44  # the right arm's own motion


@dataclass(frozen=True)
class Rig:
    """What one config's logs hold, with the robot's defaults resolved."""

    robot: str
    cameras: tuple[Camera, ...]
    camera_hz: float
    compressed: bool
    tactile: tuple[Tactile, ...]
    tactile_hz: float
    taxel: bool
    ft_hz: float | None

    @property
    def standard(self) -> bool:
        """The standard rig, whose logs are those of `ros.topic_types`."""
        return (self.robot == "panda" and [c.name for c in self.cameras] == ["third_person", "wrist"]
                and self.camera_hz == RIG_DEFAULTS["camera_hz"] and [t.name for t in self.tactile] == ["left", "right"]
                and self.tactile_hz == RIG_DEFAULTS["tactile_hz"] and not self.taxel and self.ft_hz is None)


def rig_of(cfg: SynthConfig) -> Rig:
    """The rig of `cfg` (validated first). arm6 turns a `cameras`, `camera_hz` or `compressed` left at its
    default into one wrist camera, 10 Hz, compressed; bimanual turns a default `cameras` into three (the
    third-person camera and both wrists)."""
    cfg.validate()
    n, hz, compressed = cfg.cameras, float(cfg.camera_hz), cfg.compressed
    if cfg.robot == "arm6":
        n = ARM6_CAMERAS if n == RIG_DEFAULTS["cameras"] else n
        hz = ARM6_CAMERA_HZ if hz == RIG_DEFAULTS["camera_hz"] else hz
        compressed = True
    elif cfg.robot == "bimanual" and n == RIG_DEFAULTS["cameras"]:
        n = BIMANUAL_CAMERAS
    cams = tuple(_CAMERAS[name] for name in CAMERA_ORDER[cfg.robot][:n])
    taxel = cfg.tactile_type == "taxel"
    tac = []
    for name in ("left", "right", "thumb")[:cfg.tactile]:
        image_r, image_t, taxel_r, taxel_t = _TACTILE_KEYS[name]
        tac.append(Tactile(name, tactile_topic(name, taxel), "" if taxel else f"xense_{name}",
                           taxel_r if taxel else image_r, taxel_t if taxel else image_t))
    return Rig(robot=cfg.robot, cameras=cams, camera_hz=hz, compressed=compressed, tactile=tuple(tac),
               tactile_hz=float(cfg.tactile_hz), taxel=taxel,
               ft_hz=None if cfg.ft_hz is None else float(cfg.ft_hz))


def topic_types(rig: Rig | SynthConfig) -> dict[str, str]:
    """Topic -> ROS2-style message type of every topic a log of this rig (or config) has, in the order the
    writers register them: cameras, tactile, robot, SpaceMouse, task, force/torque."""
    rig = rig if isinstance(rig, Rig) else rig_of(rig)
    if rig.standard:
        return ros.topic_types(rig.compressed)
    cam = ros.COMPRESSED if rig.compressed else ros.IMAGE
    sfx = COMPRESSED_SUFFIX if rig.compressed else ""
    out = {c.topic + sfx: cam for c in rig.cameras}
    out.update({t.topic: ros.FLOAT32_ARRAY if rig.taxel else ros.IMAGE for t in rig.tactile})
    if rig.robot == "panda":
        out.update({TOPIC_FRANKA: ros.FRANKA, TOPIC_JOINTS: ros.JOINT_STATE, TOPIC_GRIPPER: ros.JOINT_STATE,
                    TOPIC_TWIST: ros.TWIST, TOPIC_JOY: ros.JOY})
    elif rig.robot == "arm6":
        out.update(dict.fromkeys((TOPIC_ARM6, TOPIC_ARM6_TARGET, TOPIC_ARM6_GRIPPER), ros.JOINT_STATE))
    else:
        out.update({arm_topic(s): ros.JOINT_STATE for s in ARMS})
        out.update({arm_target_topic(s): ros.JOINT_STATE for s in ARMS})
    out[TOPIC_TASK] = ros.STRING
    if rig.ft_hz is not None:
        out[TOPIC_FT] = ros.WRENCH
    return out


# -- the 6-axis arm ------------------------------------------------------------------------------------------

# A UR5e-sized arm: shoulder height, upper arm and forearm lengths, wrist offsets, and the gripper's length
# from the flange to the fingertips [m].
UR_D1, UR_A2, UR_A3, UR_D4, UR_D5, UR_D6 = 0.1625, 0.425, 0.3922, 0.1333, 0.0997, 0.0996
ARM6_TOOL = 0.16
ARM6_BASE_X = -0.12  # its base sits behind the Panda's, so the workspace is well inside its reach


def arm6_q(ee: F64) -> F64:
    """Joint positions (N, 6) that put a 6-axis arm's tool, pointing down, at the hand poses `ee` (N, 4, 4):
    the closed-form elbow-up solution of a top-down grasp (wrist_2 held at -pi/2, wrist_3 turning with the
    hand's yaw)."""
    p = ee[:, :3, 3] - np.array([ARM6_BASE_X, 0.0, 0.0])
    yaw = np.unwrap(np.arctan2(ee[:, 1, 0], ee[:, 0, 0]))
    wx, wy, wz = p[:, 0], p[:, 1], p[:, 2] + ARM6_TOOL + UR_D6 + UR_D5  # wrist_1's centre above the tool
    r = np.maximum(np.hypot(wx, wy), UR_D4 + 1e-3)
    pan = np.arctan2(wy, wx) + np.arcsin(UR_D4 / r)
    rho, dz = np.sqrt(r * r - UR_D4 * UR_D4), wz - UR_D1
    cos_e = np.clip((rho * rho + dz * dz - UR_A2 ** 2 - UR_A3 ** 2) / (2 * UR_A2 * UR_A3), -1.0, 1.0)
    elbow = np.arccos(cos_e)
    lift = -(np.arctan2(dz, rho) + np.arctan2(UR_A3 * np.sin(elbow), UR_A2 + UR_A3 * np.cos(elbow)))
    wrist1 = -np.pi / 2 - lift - elbow  # keeps the tool vertical
    return np.stack([pan, lift, elbow, wrist1, np.full_like(pan, -np.pi / 2), yaw - pan], -1)


def arm6_effort(q: F64, load: F64) -> F64:
    """Rough gravity torques of a UR5e-sized arm plus the contact's push [Nm]; not a dynamics model."""
    lift, elbow, w1 = q[:, 1], q[:, 2], q[:, 3]
    out = np.zeros_like(q)
    out[:, 1] = -(34.0 * np.cos(lift) + 12.0 * np.cos(lift + elbow)) + 4.0 * load
    out[:, 2] = -12.0 * np.cos(lift + elbow) + 2.5 * load
    out[:, 3] = -1.2 * np.cos(lift + elbow + w1) + 0.4 * load
    out[:, 4] = 0.2 * np.sin(q[:, 4])
    return out


# -- the bimanual rig's right arm -------------------------------------------------------------------------------

RIGHT_BASE_Y = -0.55  # the right arm's base, beside the left (task) arm's at the origin [m]
_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])  # joint signs of the mirror image in y
_MIRROR_OFFSET = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2])  # keeps the hand's 45 degrees


@dataclass(frozen=True)
class RightArm:
    """The bimanual rig's second arm: it mirrors the task arm at half the amplitude (steadying the scene
    from the other side) with a slow motion of its own, and half-closes its gripper when the other grasps."""

    script: Script
    phases: F64  # (7,) phases of its own motion
    base: F64  # (4, 4) base -> world

    @classmethod
    def of(cls, script: Script, rng: np.random.Generator) -> RightArm:
        base = np.eye(4)
        base[1, 3] = RIGHT_BASE_Y
        return cls(script, rng.uniform(0.0, 2 * np.pi, 7), base)

    def q_at(self, t_s: npt.ArrayLike) -> F64:
        """Joint positions (N, 7) at times [s]."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        home = Q_HOME * _MIRROR + _MIRROR_OFFSET
        mirrored = self.script.sample(self.script.q, t) * _MIRROR + _MIRROR_OFFSET
        own = 0.04 * np.sin(2 * np.pi * 0.15 * t[:, None] + self.phases[None, :])
        return np.asarray(home + 0.5 * (mirrored - home) + own, dtype=np.float64)

    def width_at(self, t_s: npt.ArrayLike) -> F64:
        w = self.script.sample(self.script.width, np.atleast_1d(np.asarray(t_s, dtype=np.float64)))
        return np.asarray(0.08 - 0.5 * (0.08 - w), dtype=np.float64)

    def q(self, t_s: float) -> F64:
        return np.asarray(self.q_at(t_s)[0], dtype=np.float64)

    def width(self, t_s: float) -> float:
        return float(self.width_at(t_s)[0])

    def ee(self, t_s: float) -> F64:
        return np.asarray(self.base @ panda_fk(self.q(t_s)), dtype=np.float64)
