"""The roles a log's topics can play, and the dataset feature each role becomes (DESIGN section 3)."""

from __future__ import annotations

from typing import Final

IMAGE_ROLES: Final[tuple[str, ...]] = ("third_person", "wrist", "tactile_left", "tactile_right")
TACTILE_ROLES: Final[tuple[str, ...]] = ("tactile_left", "tactile_right")
LOWDIM_ROLES: Final[tuple[str, ...]] = ("robot_state", "joint_states", "gripper", "spacemouse_twist",
                                         "spacemouse_joy")
ALL_ROLES: Final[tuple[str, ...]] = IMAGE_ROLES + LOWDIM_ROLES

FEATURE_KEY: Final[dict[str, str]] = {
    "third_person": "observation.images.third_person",
    "wrist": "observation.images.wrist",
    "tactile_left": "observation.tactile.left",
    "tactile_right": "observation.tactile.right",
}

FPS: Final[int] = 30
