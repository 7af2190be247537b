"""tactool's dataset contract (DESIGN section 3): feature keys, dtypes, names and the meta/tactool layout."""

from __future__ import annotations

import itertools
from typing import Any, Literal

from tactool.core.episode import SPACEMOUSE_NAMES, STATE_NAMES
from tactool.core.roles import is_tactile_key, key_name

TactileStorage = Literal["video", "image"]

ROBOT_TYPE = "franka"  # the standard rig's; other robots' from `convert --robot-type` or the log
UNKNOWN_ROBOT = "unknown"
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
                   tactile_storage: TactileStorage, state_names: tuple[str, ...] = STATE_NAMES,
                   extras: dict[str, tuple[str, ...]] | None = None,
                   arrays: dict[str, tuple[int, ...]] | None = None) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec for the image streams present (`image_shapes`: feature key -> (H, W, 3), cameras
    first), the non-image tactile views (`arrays`: key -> shape, float32) and the low-dimensional features;
    delta has one entry per tactile view, image views first, in their order."""
    feats: dict[str, dict[str, Any]] = {}
    for key, shape in image_shapes.items():
        dtype = tactile_storage if is_tactile_key(key) else "video"
        feats[key] = {"dtype": dtype, "shape": tuple(shape), "names": ["height", "width", "channels"]}
    for key, dims in (arrays or {}).items():  # flat: lerobot 0.6's aggregate_datasets cannot join (H, W, C) floats
        flat = ["_".join(map(str, ix)) for ix in itertools.product(*(range(d) for d in dims))]
        feats[key] = {"dtype": "float32", "shape": (len(flat),), "names": flat}
    feats[STATE] = {"dtype": "float32", "shape": (len(state_names),), "names": list(state_names)}
    feats[ACTION] = {"dtype": "float32", "shape": (len(action_names),), "names": list(action_names)}
    views = [key_name(k) for k in [*image_shapes, *(arrays or {})] if is_tactile_key(k)]
    if views:
        feats[CONTACT_DELTA] = {"dtype": "float32", "shape": (len(views),), "names": views}
        feats[CONTACT_RHO] = {"dtype": "float32", "shape": (1,), "names": ["rho"]}
        feats[CONTACT_GATE] = {"dtype": "float32", "shape": (1,), "names": ["gate"]}
    feats[SPACEMOUSE] = {"dtype": "float32", "shape": (len(SPACEMOUSE_NAMES),), "names": list(SPACEMOUSE_NAMES)}
    for key, names in (extras or {}).items():  # observation.wrench, observation.effort
        feats[key] = {"dtype": "float32", "shape": (len(names),), "names": list(names)}
    return feats
