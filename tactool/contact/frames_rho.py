"""rho from a dataset's stored tactile frames, and from the raw frames of the logs it was converted from."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.gate import GateState
from tactool.core.roles import is_tactile_key
from tactool.dataset.frames import episode_frames
from tactool.errors import DatasetError

F64 = npt.NDArray[np.float64]


class FrameTicker:
    """Counts decoded frames for a progress callback(done, total)."""

    def __init__(self, total: int, progress: Callable[[int, int], None] | None) -> None:
        self.total, self.done, self.progress = total, 0, progress

    def __call__(self) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total)


def side_deltas(frames: Any, resize: int | None, on_frame: Callable[[], None] | None = None) -> F64:
    """delta_t of one tactile view over an iterable of frames, delta_0 = 0, holding two frames at a time."""
    state = GateState(resize=resize)
    out: list[float] = []
    for f in frames:
        out.append(state.delta("side", f))
        if on_frame is not None:
            on_frame()
    return np.asarray(out, dtype=np.float64)


def dataset_deltas(root: Path, views: Sequence[str], episode: dict[str, Any], resize: int | None,
                   on_frame: Callable[[], None] | None = None) -> F64:
    """(T, N) deltas of one episode from the dataset's frames of the N tactile `views` (feature keys); the
    views decode at once (PyAV and the L1 norm release the GIL)."""
    if not views:
        raise DatasetError(f"{root}: no tactile view to compute rho from")
    from tactool.dataset.reader import info, read_columns

    feats = info(root)["features"]
    arrays = [k for k in views if feats.get(k, {}).get("dtype") == "float32"]  # taxel views: columns, not frames
    cols = read_columns(root, arrays, [int(episode["episode_index"])]) if arrays else {}
    with ThreadPoolExecutor(max_workers=len(views)) as pool:
        jobs = [pool.submit(side_deltas, cols[k] if k in cols else episode_frames(root, k, episode), resize,
                            on_frame if i == 0 else None) for i, k in enumerate(views)]
        return np.stack([j.result() for j in jobs], axis=1)


def source_deltas(man: dict[str, Any], episode_index: int, resize: int | None) -> F64:
    """(T, N) deltas of one episode from the raw tactile frames of the log it came from (per the manifest:
    same mapping, same sync settings, so the same grid)."""
    from tactool.core.sync import SyncSettings
    from tactool.logjob import open_job

    src_rec = next((s for s in man.get("sources", []) if int(s.get("episode_index", -1)) == episode_index), None)
    if src_rec is None:
        raise DatasetError(f"the manifest lists no source log for episode {episode_index}")
    path = Path(src_rec["path"])
    if not path.exists():
        raise DatasetError(f"{path}: source log of episode {episode_index} is gone (use --reference DATASET)")
    size = src_rec.get("size_bytes")
    if size is not None:
        from tactool.files import sha256_of

        now = sha256_of(path)
        if now != (size, src_rec.get("sha256")):
            raise DatasetError(f"{path}: source log of episode {episode_index} changed since conversion "
                               "(size/sha256 differ from the manifest)")
    sync = SyncSettings(**man.get("sync", {}))
    action_mode = (man.get("action") or {}).get("mode", "ee-next")
    with open_job(path, mapping=src_rec["mapping"], task="", sync=sync, action_mode=action_mode) as job:
        ep = job.episode
        tactile = {k: p for k, p in ep.images.items() if is_tactile_key(k)}
        if not tactile:
            raise DatasetError(f"{path}: episode {episode_index} has no tactile stream in its source log")
        job.episode = ep = dataclasses.replace(ep, images=tactile)  # decode the tactile views only
        state = GateState(resize=resize)
        out = np.zeros((ep.length, len(tactile)))
        for k, fr in enumerate(job.frames()):
            out[k] = state.step_views({key: fr[key] for key in tactile})[0]
    return out
