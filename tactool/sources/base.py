"""The seam between container formats and the rest of tactool.

A source opens one log (a file or a bag folder) and yields its messages in log-time order as `Message`
records whose `msg` is a deserialised message object (attribute access, as rosbags and mcap_ros2 give) or,
for the folder format, a small record of tactool's own. Sources know nothing of roles, grids or LeRobot.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str  # ROS2 style, e.g. "sensor_msgs/msg/Image"
    count: int  # messages the container advertises for this topic
    start_ns: int | None = None
    end_ns: int | None = None


@dataclass(frozen=True)
class Message:
    topic: str
    msgtype: str
    index: int  # index of this message within its topic, 0-based, in log order
    log_time_ns: int
    msg: Any  # deserialised message object


class LogSource(Protocol):
    """One log. Use as a context manager; `messages` may be called more than once (conversion reads twice)."""

    path: Path
    format: str  # "rosbag1" | "rosbag2-sqlite3" | "rosbag2-mcap" | "mcap" | "folder" | "hdf5"

    def __enter__(self) -> LogSource: ...

    def __exit__(self, *exc: object) -> None: ...

    def topics(self) -> list[TopicInfo]: ...

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        """Messages of `topics` (all when None) in log-time order. Raises SourceError naming the file,
        topic and message index when the container is damaged; never stops silently early."""
        ...
