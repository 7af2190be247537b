"""What a log holds: format, size, time span, topics with counts and rates, and the mapping tactool would use.

The result is plain JSON (it backs `tactool inspect LOG --json`). Only indexes and summaries are read, never
message payloads, so inspecting a large log is quick.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tactool.errors import MappingError
from tactool.mapping import TASK_TOPICS, detect, left_out
from tactool.sources import detect_format, open_log


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _rate(count: int, first: int | None, last: int | None) -> float | None:
    if count < 2 or first is None or last is None or last <= first:
        return None
    return (count - 1) / ((last - first) / 1e9)


def inspect_log(path: Path) -> dict[str, Any]:
    """Raises SourceError when the log cannot be opened; a mapping problem is reported, not raised."""
    path = Path(path)
    fmt = detect_format(path)
    with open_log(path) as src:
        topics = src.topics()
        notes = list(getattr(src, "notes", []))
    starts = [t.start_ns for t in topics if t.start_ns is not None]
    ends = [t.end_ns for t in topics if t.end_ns is not None]
    start, end = (min(starts), max(ends)) if starts and ends else (None, None)
    report: dict[str, Any] = {
        "path": str(path),
        "format": fmt,
        "size_bytes": _size(path),
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) / 1e9 if start is not None and end is not None else 0.0,
        "message_count": sum(t.count for t in topics),
        "topics": [
            {"name": t.name, "msgtype": t.msgtype, "count": t.count,
             "rate_hz": _rate(t.count, t.start_ns, t.end_ns), "first_ns": t.start_ns, "last_ns": t.end_ns}
            for t in topics
        ],
    }
    if notes:
        report["notes"] = notes
    try:
        mp = detect(topics, path)
        report["mapping"] = mp.to_dict()
        report["left_out"] = left_out(topics, mp, TASK_TOPICS)
    except MappingError as err:
        report["mapping"] = None
        report["mapping_error"] = str(err)
    return report
