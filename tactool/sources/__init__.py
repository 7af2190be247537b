"""Container formats: ROS1 bags, ROS2 bags (sqlite3 / mcap), plain MCAP, tactool's folder format and the
Dream-Tac authors' HDF5 episodes."""

from tactool.sources.base import LogSource, Message, TopicInfo
from tactool.sources.open import FORMATS, detect_format, find_logs, open_log

__all__ = ["FORMATS", "LogSource", "Message", "TopicInfo", "detect_format", "find_logs", "open_log"]
