"""The tactile frames of a dataset by episode and side, read through tactool.dataset only, with episode
selection and subsampling (a stride, a cap per episode) so a t-SNE of many episodes stays affordable."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.roles import key_name, recognised
from tactool.errors import DatasetError

U8 = npt.NDArray[np.uint8]
I64 = npt.NDArray[np.int64]

DEFAULT_KEYS: dict[str, str] = {"left": "observation.tactile.left", "right": "observation.tactile.right"}


def tactile_keys(root: Path, sides: Sequence[str] = ("left", "right"),
                 keys: Mapping[str, str] | None = None) -> dict[str, str]:
    """side -> image feature key, for the sides asked. `keys` overrides the defaults (a side not in
    DEFAULT_KEYS must be given there); every key must be an image or video feature of the dataset."""
    from tactool.dataset.reader import info

    feats = info(root).get("features", {})
    found = {key_name(k): k for k in recognised(feats)}  # other rigs' and other tools' tactile views
    if keys is None and tuple(sides) == ("left", "right") and not set(DEFAULT_KEYS.values()) <= set(feats):
        sides = tuple(found) or sides
    table = {**DEFAULT_KEYS, **found, **(keys or {})}
    image_keys = [k for k, v in feats.items() if v.get("dtype") in ("video", "image")]
    out: dict[str, str] = {}
    for side in sides:
        key = table.get(side)
        if key is None:
            raise DatasetError(f"{root}: no feature key for side {side!r}; give one (e.g. {side}=FEATURE)")
        if key not in image_keys:
            raise DatasetError(f"{root}: no image feature {key!r} for side {side!r} "
                               f"(image features: {', '.join(image_keys) or 'none'})")
        out[side] = key
    if not out:
        raise DatasetError(f"{root}: no tactile side selected")
    return out


def select_frames(length: int, every: int = 1, max_per_episode: int | None = None) -> I64:
    """Frame indices kept of an episode: every `every`-th from 0; then, when more than `max_per_episode`
    remain, that many spread evenly over them (first and last kept)."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    idx: I64 = np.arange(0, max(0, length), every, dtype=np.int64)
    if max_per_episode is not None:
        if max_per_episode < 1:
            raise ValueError(f"max_per_episode must be >= 1, got {max_per_episode}")
        if len(idx) > max_per_episode:
            pick = np.unique(np.round(np.linspace(0, len(idx) - 1, max_per_episode)).astype(np.int64))
            idx = idx[pick]
    return idx


def episode_rows(root: Path, episodes: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """Rows of episodes_table, in index order, for the episodes asked (all when None)."""
    from tactool.dataset.reader import episodes_table

    rows = episodes_table(root)
    if episodes is None:
        return rows
    by_index = {int(r["episode_index"]): r for r in rows}
    missing = sorted(set(int(e) for e in episodes) - set(by_index))
    if missing:
        raise DatasetError(f"{root}: no episode {', '.join(map(str, missing))} "
                           f"(the dataset has {len(rows)} episodes, {min(by_index, default=0)}..."
                           f"{max(by_index, default=0)})")
    return [by_index[e] for e in sorted(set(int(e) for e in episodes))]


def frames_at(root: Path, key: str, row: dict[str, Any], indices: I64, chunk: int = 64) -> Iterator[tuple[I64, U8]]:
    """(frame indices, frames (n, H, W, 3)) in chunks of at most `chunk`, for the sorted `indices` of one
    episode: decodes from the first wanted frame and stops after the last, so memory stays one chunk."""
    from tactool.dataset.frames import episode_frames

    if len(indices) == 0:
        return
    wanted = np.unique(np.asarray(indices, dtype=np.int64))
    last = int(wanted[-1])
    keep = set(wanted.tolist())
    it = episode_frames(root, key, row, int(wanted[0]))
    buf_i: list[int] = []
    buf_f: list[U8] = []
    try:
        for n, frame in enumerate(it, int(wanted[0])):
            if n in keep:
                buf_i.append(n)
                buf_f.append(frame)
                if len(buf_i) == chunk:
                    yield np.asarray(buf_i, np.int64), np.stack(buf_f)
                    buf_i, buf_f = [], []
            if n == last:
                break
    finally:
        it.close()
    if buf_i:
        yield np.asarray(buf_i, np.int64), np.stack(buf_f)


def iter_tactile(root: Path, *, sides: Sequence[str] = ("left", "right"), episodes: Sequence[int] | None = None,
                 every: int = 1, max_per_episode: int | None = None, keys: Mapping[str, str] | None = None,
                 chunk: int = 64) -> Iterator[tuple[int, str, I64, U8]]:
    """(episode index, side, frame indices, frames) over the selected episodes and sides, in chunks."""
    feature = tactile_keys(root, sides, keys)
    for row in episode_rows(root, episodes):
        idx = select_frames(int(row["length"]), every, max_per_episode)
        for side, key in feature.items():
            for fi, frames in frames_at(root, key, row, idx, chunk):
                yield int(row["episode_index"]), side, fi, frames
