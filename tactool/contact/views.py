"""Which features of a dataset are its tactile views: tactool's observation.tactile.NAME, or the image
features of datasets other tools recorded (lerobot forks store tactile sensors as cameras, under
observation.images.NAME, with NAME saying what they are, e.g. Xense's recorder's sensor_<serial>)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from tactool.core.roles import TACTILE_PREFIX, is_frames, is_taxels, key_name, recognised
from tactool.errors import DatasetError

__all__ = ["check_views", "recognised", "resolve_views"]


def check_views(root: Any, features: Mapping[str, Any], keys: Sequence[str]) -> None:
    """DatasetError naming the dataset and the key for a view it lacks or that is not image frames."""
    for k in keys:
        if k not in features:
            raise DatasetError(f"{root}: no feature {k}")
        if not (is_frames(features[k]) or (k.startswith(TACTILE_PREFIX) and is_taxels(features[k]))):
            raise DatasetError(f"{root}: {k} is {features[k].get('dtype')}, not an image or video feature")


def resolve_views(root: Any, features: Mapping[str, Any], given: Sequence[str] = (),
                  left: str | None = None, right: str | None = None) -> dict[str, str]:
    """name -> feature key of the views to compute rho from: `given` (--tactile, repeatable), or --left /
    --right, or those recognised. DatasetError naming the dataset when a key is missing, not frames, or
    nothing is recognised."""
    if given:
        keys = list(dict.fromkeys(given))
    elif left or right:
        found = recognised(features)
        keys = [left or next((k for k in found if key_name(k) == "left"), "observation.tactile.left"),
                right or next((k for k in found if key_name(k) == "right"), "observation.tactile.right")]
    else:
        keys = recognised(features)
        if not keys:
            frames = [k for k, v in features.items() if is_frames(v)]
            raise DatasetError(f"{root}: no tactile view recognised among its frame features "
                               f"({', '.join(frames) or 'none'}); name them with --tactile KEY (repeatable)")
    check_views(root, features, keys)
    if (left or right) and not given:
        names = ["left", "right"]
    else:
        names = [key_name(k) for k in keys]
        if len(set(names)) < len(names):
            names = [k.replace(".", "_") for k in keys]
    return dict(zip(names, keys, strict=True))
