"""What both exports share: choosing episodes, reading one episode's columns, metadata and frames, and the
staging folder that is renamed into place only when the whole export is written."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.episode import STATE_NAMES
from tactool.core.roles import is_image_key, role_of_key
from tactool.dataset.publish import building, check_target
from tactool.dataset.schema import ACTION, CONTACT_DELTA, CONTACT_GATE, CONTACT_RHO, SPACEMOUSE, STATE
from tactool.errors import DatasetError

F64 = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]  # (frames done, frames in all)
COLUMNS = (STATE, ACTION, CONTACT_RHO, CONTACT_GATE, CONTACT_DELTA, SPACEMOUSE)


@dataclass
class ExportResult:
    out: Path
    episodes: list[dict[str, Any]] = field(default_factory=list)  # episode_index, path, frames, bytes
    frames: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), "episodes": self.episodes, "frames": self.frames,
                "bytes": sum(int(e["bytes"]) for e in self.episodes), "seconds": round(self.seconds, 3)}


@dataclass
class SourceEpisode:
    """One dataset episode: its columns as float64 (N, n) arrays, by feature key."""

    root: Path
    index: int
    length: int
    row: dict[str, Any]  # the episode's row of meta/episodes
    task: str
    meta: dict[str, Any]  # tactool's per-episode metadata ({} for datasets tactool did not write)
    fps: float
    cols: dict[str, F64]
    names: dict[str, list[str]]  # feature key -> dimension names
    image_keys: dict[str, str]  # role -> feature key, for the image features the dataset has

    def part(self, key: str, wanted: tuple[str, ...]) -> F64:
        """Columns of `key` by name, in the order of `wanted`."""
        names = self.names.get(key, [])
        if missing := [n for n in wanted if n not in names]:
            raise DatasetError(f"{self.root}: {key} has no {', '.join(missing)} (names: {', '.join(names)})")
        return self.cols[key][:, [names.index(n) for n in wanted]]

    def robot(self) -> tuple[F64, F64, F64, F64]:
        """(joints (N, 7), gripper width (N,), ee position (N, 3), ee rotation vector (N, 3)) of the state."""
        s = self.part(STATE, STATE_NAMES)
        return s[:, :7], s[:, 7], s[:, 8:11], s[:, 11:14]

    @property
    def gripper_from_buttons(self) -> bool:
        """Whether the action's gripper command came from SpaceMouse buttons (ingest names it gripper_close):
        only then do the exports carry the SpaceMouse, whose buttons would otherwise turn a gripper_width_next
        action into a latched command of zeros on re-import."""
        names = self.names.get(ACTION, [])
        return bool(names) and names[-1] == "gripper_close" and SPACEMOUSE in self.cols

    def frames(self) -> Iterator[dict[str, npt.NDArray[np.uint8]]]:
        """{role: (H, W, 3) uint8 RGB} for each frame, all image features decoded in lockstep."""
        from tactool.dataset.frames import episode_frames

        its = {role: episode_frames(self.root, key, self.row) for role, key in self.image_keys.items()}
        try:
            for _ in range(self.length):
                yield {role: next(it) for role, it in its.items()}
        finally:
            for it in its.values():
                it.close()


def parse_episodes(text: str | None) -> list[int] | None:
    """The one episode syntax ("0,2,5-7", tactool.core.selection); None or "" -> None (all)."""
    from tactool.core.selection import parse_episodes as parse

    if not text or not text.strip():
        return None
    try:
        return parse(text)
    except ValueError as err:
        raise DatasetError(f"--episodes {text!r}: {err}") from err


def select(root: Path, episodes: list[int] | None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(info.json, the chosen rows of meta/episodes); an index the dataset lacks is an error."""
    from tactool.dataset.reader import episodes_table, info

    inf = info(root)
    rows = episodes_table(root)
    if episodes is None:
        return inf, rows
    have = {int(r["episode_index"]): r for r in rows}
    if missing := [e for e in episodes if e not in have]:
        raise DatasetError(f"{root}: no episode {', '.join(map(str, missing))} (it has {len(rows)}: "
                           f"{min(have, default=0)}..{max(have, default=-1)})")
    return inf, [have[e] for e in episodes]


def read_episode(root: Path, inf: dict[str, Any], row: dict[str, Any]) -> SourceEpisode:
    from tactool.dataset.reader import episode_meta_of, float_features, read_columns

    feats = inf.get("features", {})
    if STATE not in feats:
        raise DatasetError(f"{root}: no {STATE} feature: nothing to export as robot state")
    index = int(row["episode_index"])
    keys = [k for k in COLUMNS if k in feats]
    cols = read_columns(root, keys, episodes=[index])
    length = int(row["length"])
    if len(cols["frame_index"]) != length:
        raise DatasetError(f"{root}: episode {index} has {len(cols['frame_index'])} data rows, its metadata says "
                           f"{length}")
    meta = episode_meta_of(root, index) or {}
    tasks = row.get("tasks") or []
    task = str(meta.get("task") or (tasks[0] if tasks else ""))
    arrays: dict[str, F64] = {k: np.asarray(cols[k], dtype=np.float64).reshape(length, -1) for k in keys}
    return SourceEpisode(root=root, index=index, length=length, row=row, task=task, meta=meta,
                         fps=float(inf.get("fps", 30)), cols=arrays, names=float_features(inf),
                         image_keys={role_of_key(k): k for k in feats if is_image_key(k)})


def notes_text(meta: dict[str, Any]) -> str | None:
    notes = meta.get("notes")
    if isinstance(notes, list):
        return "; ".join(str(n) for n in notes) or None
    return str(notes) if notes else None


@contextmanager
def staged(src: Path, out: Path, overwrite: bool) -> Iterator[Path]:
    """A staging folder of the export's own beside `out` to write into; renamed to `out` when the block ends
    without an error, deleted otherwise. An existing `out` is refused unless `overwrite`, and replaced only at
    the rename."""
    target = check_target(src, out, in_place=False, overwrite=overwrite)
    with building(target, "export", "the export") as build:
        yield build.staging


def run_export(src: Path, out: Path, episodes: list[int] | None, overwrite: bool,
               write: Callable[[SourceEpisode, Path, Callable[[], None]], Path],
               progress: Progress | None) -> ExportResult:
    """Shared loop: `write(episode, staging folder, frame_done)` writes one episode and returns its path."""
    started = time.perf_counter()
    src = Path(src)
    inf, rows = select(src, episodes)
    total = sum(int(r["length"]) for r in rows)
    res = ExportResult(out=Path(out))
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    with staged(src, Path(out), overwrite) as stage:
        for row in rows:
            ep = read_episode(src, inf, row)
            path = write(ep, stage, tick)
            size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() \
                else path.stat().st_size
            res.episodes.append({"episode_index": ep.index, "path": str(Path(out) / path.name),
                                 "frames": ep.length, "bytes": size})
            res.frames += ep.length
    res.seconds = time.perf_counter() - started
    return res
