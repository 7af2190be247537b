"""The roles a log's topics can play, and the dataset feature each becomes (DESIGN section 3).

Image streams are open-ended: any number of cameras (`observation.images.<name>`) and tactile sensors
(`observation.tactile.<name>`). The standard rig's four keep the names of mapping files of version 1: the
roles third_person and wrist are the cameras of those names, tactile_left and tactile_right the tactile
sensors left and right. An image stream's role (the label its episode metadata and the viewer use) is its
camera name, or "tactile_" + its tactile name, which gives those same four labels for the standard rig.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any, Final

IMAGE_ROLES: Final[tuple[str, ...]] = ("third_person", "wrist", "tactile_left", "tactile_right")
TACTILE_ROLES: Final[tuple[str, ...]] = ("tactile_left", "tactile_right")
LOWDIM_ROLES: Final[tuple[str, ...]] = ("robot_state", "joint_states", "gripper", "spacemouse_twist",
                                         "spacemouse_joy", "wrench", "joint_target", "pose_target")
ARM_ROLES: Final[tuple[str, ...]] = ("robot_state", "joint_states", "gripper", "joint_target",
                                     "pose_target")  # one arm's streams
ALL_ROLES: Final[tuple[str, ...]] = IMAGE_ROLES + LOWDIM_ROLES

CAMERA_PREFIX: Final[str] = "observation.images."
TACTILE_PREFIX: Final[str] = "observation.tactile."
TACTILE_ROLE_PREFIX: Final[str] = "tactile_"
STANDARD_CAMERAS: Final[tuple[str, ...]] = ("third_person", "wrist")
STANDARD_TACTILE: Final[tuple[str, ...]] = ("left", "right")
NAME_RE: Final[re.Pattern[str]] = re.compile(r"^[a-z][a-z0-9_]*$")  # a camera or tactile sensor name

FEATURE_KEY: Final[dict[str, str]] = {
    "third_person": "observation.images.third_person",
    "wrist": "observation.images.wrist",
    "tactile_left": "observation.tactile.left",
    "tactile_right": "observation.tactile.right",
}

FPS: Final[int] = 30  # the default grid rate (`convert --fps`); a dataset's own is its info.json fps


def camera_key(name: str) -> str:
    return CAMERA_PREFIX + name


def tactile_key(name: str) -> str:
    return TACTILE_PREFIX + name


def is_camera_key(key: str) -> bool:
    return key.startswith(CAMERA_PREFIX)


def is_tactile_key(key: str) -> bool:
    return key.startswith(TACTILE_PREFIX)


def is_image_key(key: str) -> bool:
    return is_camera_key(key) or is_tactile_key(key)


def key_name(key: str) -> str:
    """"observation.tactile.left" -> "left"."""
    return key.rsplit(".", 1)[-1]


def role_of_key(key: str) -> str:
    """The label of an image stream: its camera name, or tactile_<name> (the version-1 role names)."""
    return TACTILE_ROLE_PREFIX + key_name(key) if is_tactile_key(key) else key_name(key)


def key_of_role(role: str) -> str:
    """The feature key of an image role of a version-1 mapping (third_person, wrist, tactile_left, ...)."""
    if role.startswith(TACTILE_ROLE_PREFIX):
        return tactile_key(role.removeprefix(TACTILE_ROLE_PREFIX))
    return camera_key(role)


def tactile_keys(keys: Iterable[str]) -> list[str]:
    """The tactile feature keys among `keys`, in their order."""
    return [k for k in keys if is_tactile_key(k)]


def camera_keys(keys: Iterable[str]) -> list[str]:
    return [k for k in keys if is_camera_key(k)]


# words that name a tactile sensor inside a camera feature's name
_TACTILE_WORDS = re.compile(r"(^|_)(tactile|tac|touch|xense|gelsight|gelsightmini|gel|digit|gelslim|tacto|9dtact|"
                            r"sensor_[a-z]*\d[a-z0-9]*)(_|$|\d)", re.IGNORECASE)


def is_frames(spec: Any) -> bool:
    """A feature spec of image frames (video or image)."""
    return isinstance(spec, dict) and spec.get("dtype") in ("video", "image")


def is_taxels(spec: Any) -> bool:
    """A feature spec of a non-image tactile view (flat float32 values)."""
    return isinstance(spec, dict) and spec.get("dtype") == "float32"


def recognised(features: Mapping[str, Any]) -> list[str]:
    """The tactile views of a dataset: observation.tactile.* frames, else camera features whose name says
    tactile; [] when neither."""
    own = [k for k in tactile_keys(features) if is_frames(features[k]) or is_taxels(features[k])]
    if own:
        return own
    return [k for k, v in features.items() if k.startswith(CAMERA_PREFIX) and is_frames(v)
            and _TACTILE_WORDS.search(key_name(k))]
