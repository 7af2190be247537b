"""tactool's dataset contract (DESIGN section 3): feature keys, dtypes, names and the meta/tactool layout."""

from __future__ import annotations

from typing import Any, Literal

from tactool.core.episode import SPACEMOUSE_NAMES, STATE_NAMES
from tactool.core.roles import FEATURE_KEY, TACTILE_ROLES

TactileStorage = Literal["video", "image"]

ROBOT_TYPE = "franka"
CONTACT_DELTA = "observation.contact.delta"
CONTACT_RHO = "observation.contact.rho"
CONTACT_GATE = "observation.contact.gate"
STATE = "observation.state"
ACTION = "action"
SPACEMOUSE = "teleop.spacemouse"
TACTOOL_META = "meta/tactool"
MANIFEST = f"{TACTOOL_META}/manifest.json"
EPISODE_META = f"{TACTOOL_META}/episodes/episode_{{index:06d}}.json"
PHASES = f"{TACTOOL_META}/phases.parquet"


def build_features(image_shapes: dict[str, tuple[int, int, int]], action_names: tuple[str, ...],
                   tactile_storage: TactileStorage) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec for the roles present (`image_shapes`: role -> (H, W, 3))."""
    feats: dict[str, dict[str, Any]] = {}
    for role, shape in image_shapes.items():
        dtype = tactile_storage if role in TACTILE_ROLES else "video"
        feats[FEATURE_KEY[role]] = {"dtype": dtype, "shape": tuple(shape),
                                    "names": ["height", "width", "channels"]}
    feats[STATE] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)}
    feats[ACTION] = {"dtype": "float32", "shape": (len(action_names),), "names": list(action_names)}
    if any(r in image_shapes for r in TACTILE_ROLES):
        feats[CONTACT_DELTA] = {"dtype": "float32", "shape": (2,), "names": ["left", "right"]}
        feats[CONTACT_RHO] = {"dtype": "float32", "shape": (1,), "names": ["rho"]}
        feats[CONTACT_GATE] = {"dtype": "float32", "shape": (1,), "names": ["gate"]}
    feats[SPACEMOUSE] = {"dtype": "float32", "shape": (len(SPACEMOUSE_NAMES),), "names": list(SPACEMOUSE_NAMES)}
    return feats
