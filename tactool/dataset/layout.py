"""Where things are in a LeRobot v3.0 dataset and in tactool's additions to it: paths, lerobot's own index
columns, the split codec of info.json, and the staging folders beside a dataset. One place, so readers and
writers agree; tests/test_layout.py checks the lerobot half against lerobot's own constants."""

from __future__ import annotations

from pathlib import Path
from typing import Final

# lerobot's files (lerobot.datasets.utils: INFO_PATH, STATS_PATH, DEFAULT_TASKS_PATH, ...)
INFO: Final = "meta/info.json"
STATS: Final = "meta/stats.json"
TASKS: Final = "meta/tasks.parquet"
DATA_DIR: Final = "data"
EPISODES_DIR: Final = "meta/episodes"
VIDEOS_DIR: Final = "videos"
IMAGES_DIR: Final = "images"
# lerobot's own per-frame columns (DEFAULT_FEATURES), in its order
INDEX_COLUMNS: Final[tuple[str, ...]] = ("timestamp", "frame_index", "episode_index", "index", "task_index")

# tactool's sidecars, which lerobot ignores
TACTOOL_META: Final = "meta/tactool"
MANIFEST: Final = f"{TACTOOL_META}/manifest.json"
EPISODE_META_DIR: Final = f"{TACTOOL_META}/episodes"
EPISODE_META: Final = f"{EPISODE_META_DIR}/episode_{{index:06d}}.json"
PHASES: Final = f"{TACTOOL_META}/phases.parquet"
SHARD_META: Final = f"{TACTOOL_META}/shard.json"  # a convert shard's log hash and episode record


def episode_meta(index: int) -> str:
    return EPISODE_META.format(index=index)


# Each tool that builds a dataset beside its target has a staging folder of its own, `.NAME.tactool-TOOL`, so
# no tool ever deletes another's. convert's ("partial") holds the finished shards that --resume needs.
STAGING_TOOLS: Final[tuple[str, ...]] = ("partial", "gate", "export", "curate", "merge")


def staging_dir(target: Path, tool: str) -> Path:
    """The staging folder of `tool` for `target`."""
    if tool not in STAGING_TOOLS:
        raise ValueError(f"unknown staging tool {tool!r} (one of {', '.join(STAGING_TOOLS)})")
    return target.parent / f".{target.name}.tactool-{tool}"


def aside_dir(target: Path, tool: str) -> Path:
    """Where `tool` moves the old `target` for the moment of replacing it (--overwrite)."""
    return target.parent / f".{target.name}.tactool-{tool}-old"


def encode_split(episodes: list[int]) -> str:
    """Episode indices -> info.json's split form: lerobot's "start:stop", comma-joined where the set is not
    one range ("0:3,5:7"); decode_split reads it back."""
    es = sorted({int(e) for e in episodes})
    parts: list[str] = []
    i = 0
    while i < len(es):
        j = i
        while j + 1 < len(es) and es[j + 1] == es[j] + 1:
            j += 1
        parts.append(f"{es[i]}:{es[j] + 1}")
        i = j + 1
    return ",".join(parts)


def decode_split(text: str) -> list[int]:
    """A split of info.json -> its episode indices, in the order given: "start:stop" ranges and single
    indices, comma-joined. ValueError names the part that is neither."""
    out: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        a, colon, b = part.partition(":")
        a, b = a.strip(), b.strip()
        if not a.isdigit() or (colon and not b.isdigit()):
            raise ValueError(f"{part!r} is not start:stop or an episode index")
        if colon and int(b) < int(a):
            raise ValueError(f"{part!r}: stop is before start")
        out.extend(range(int(a), int(b)) if colon else [int(a)])
    return out
