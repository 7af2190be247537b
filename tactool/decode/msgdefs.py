"""Message definitions tactool ships for types that logs often lack (franka_msgs in Humble .db3 bags).

The ROS1 definitions are franka_ros's; the ROS2 ones are the same fields with the lower-case names that ROS2
IDL requires (franka_ros2's FrankaState), which is also what logs of ROS2 stacks carry.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any, Literal

MSG_DIR = Path(__file__).parent / "msgs"

RosVersion = Literal["ros1", "ros2"]


@cache
def custom_types(ros: RosVersion) -> dict[str, Any]:
    """All shipped types as rosbags type definitions, ready for `typestore.register`."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for path in sorted((MSG_DIR / ros).glob("*/*.msg")):
        name = f"{path.parent.name}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(), name))
    return types
