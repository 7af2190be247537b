"""`tactool curate trim`: cut idle heads and tails of episodes.

A frame is idle when nothing is commanded and nothing touches:
- commanded motion is the operator's input where the dataset records it: a SpaceMouse axis
  (teleop.spacemouse, normalised to [-1, 1]) deflected beyond `spacemouse_threshold` or a button pressed;
  and, whatever the teleop device, the action changing from the previous frame by more than
  `action_threshold` in any dimension (m, rad or the gripper command, in the dataset's action units: with
  ee-next actions that is the commanded end-effector target moving). Either one is motion.
- contact is the gate at or above the phase threshold `on`, or a frame in a contact phase.
A run of idle frames at the start or end longer than `idle_seconds` is cut, keeping `margin_seconds` of it
next to the first (last) active frame. An episode idle from start to end is left whole (filter it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.phases import CONTACT
from tactool.curate import provenance, rebuild
from tactool.curate.source import Source, load, parse_episodes
from tactool.dataset.schema import ACTION, CONTACT_GATE, SPACEMOUSE
from tactool.errors import DatasetError


@dataclass(frozen=True)
class TrimOptions:
    idle_seconds: float = 1.0
    margin_seconds: float = 0.2
    spacemouse_threshold: float = 0.05  # above the spacenav driver's usual dead band
    action_threshold: float = 1e-4  # 0.1 mm, 0.1 mrad, or any gripper command change
    episodes: str | None = None  # only these episodes; default all

    def __post_init__(self) -> None:
        if self.idle_seconds <= 0 or self.margin_seconds < 0:
            raise DatasetError("--idle-seconds must be > 0 and --margin-seconds >= 0")
        if self.margin_seconds >= self.idle_seconds:
            raise DatasetError(f"--margin-seconds {self.margin_seconds:g} must be below --idle-seconds "
                               f"{self.idle_seconds:g}, or nothing is ever cut")


@dataclass
class Cut:
    episode: int
    frames: int
    head: int  # frames cut at the start
    tail: int  # frames cut at the end
    idle_head: int  # idle frames found at the start (cut or not)
    idle_tail: int
    note: str = ""

    @property
    def kept(self) -> int:
        return self.frames - self.head - self.tail


@dataclass
class TrimResult:
    source: Path
    cuts: list[Cut]
    written: rebuild.Result | None


def idle(moving: npt.NDArray[np.bool_], contact: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    return ~moving & ~contact


def motion(spacemouse: npt.NDArray[np.float64] | None, action: npt.NDArray[np.float64] | None,
           opts: TrimOptions) -> npt.NDArray[np.bool_]:
    """Per frame: is motion commanded (see the module docstring)?"""
    n = len(spacemouse) if spacemouse is not None else len(action) if action is not None else 0
    moving = np.zeros(n, dtype=bool)
    if spacemouse is not None:
        moving |= np.abs(spacemouse[:, :6]).max(axis=1) > opts.spacemouse_threshold
        if spacemouse.shape[1] > 6:
            moving |= (spacemouse[:, 6:] > 0.5).any(axis=1)
    if action is not None and len(action) > 1:
        moving[1:] |= np.abs(np.diff(action, axis=0)).max(axis=1) > opts.action_threshold
    return moving


def plan_cut(episode: int, still: npt.NDArray[np.bool_], fps: float, opts: TrimOptions) -> Cut:
    n = len(still)
    if still.all():
        return Cut(episode, n, 0, 0, n, n, "idle throughout: left whole")
    head = int(np.argmin(still))  # first active frame
    tail = int(np.argmin(still[::-1]))
    margin = round(opts.margin_seconds * fps)
    cut_head = head - margin if head > opts.idle_seconds * fps else 0
    cut_tail = tail - margin if tail > opts.idle_seconds * fps else 0
    return Cut(episode, n, max(cut_head, 0), max(cut_tail, 0), head, tail)


def plan(src: Source, opts: TrimOptions) -> list[Cut]:
    from tactool.dataset import phasefile as phases_io
    from tactool.dataset.reader import read_columns

    feats = src.info["features"]
    keys = [k for k in (SPACEMOUSE, ACTION, CONTACT_GATE) if k in feats]
    if SPACEMOUSE not in feats and ACTION not in feats:
        raise DatasetError(f"{src.root}: neither {SPACEMOUSE} nor {ACTION}: no commanded motion to judge idle by")
    only = set(parse_episodes(opts.episodes, src.n, src.root, "--episodes")) if opts.episodes else None
    cols = read_columns(src.root, keys)
    ei = cols["episode_index"].astype(np.int64)
    bounds = np.searchsorted(ei, np.arange(src.n + 1))
    params = src.phase_params()
    phase = None
    if CONTACT_GATE in feats:
        ph = phases_io.load(src.root, params)[0]
        order = np.lexsort((ph["frame_index"], ph["episode_index"]))
        if len(order) != len(ei):
            raise DatasetError(f"{src.root}: the phases cover {len(order)} frames, the data {len(ei)}")
        phase = ph["phase"][order]
    cuts = []
    for e in range(src.n):
        a, b = int(bounds[e]), int(bounds[e + 1])
        if b - a != src.length(e):
            raise DatasetError(f"{src.root}/data: episode {e} has {b - a} rows, meta/episodes says {src.length(e)}")
        sm = cols[SPACEMOUSE][a:b].reshape(b - a, -1) if SPACEMOUSE in cols else None
        act = cols[ACTION][a:b].reshape(b - a, -1) if ACTION in cols else None
        touch = np.zeros(b - a, dtype=bool)
        if CONTACT_GATE in cols and phase is not None:
            touch = (cols[CONTACT_GATE][a:b].reshape(-1) >= params.on) | (phase[a:b] == CONTACT)
        still = idle(motion(sm, act, opts), touch)
        c = plan_cut(e, still, src.fps, opts)
        if only is not None and e not in only:
            c = Cut(e, c.frames, 0, 0, c.idle_head, c.idle_tail, "not in --episodes")
        cuts.append(c)
    return cuts


def trim_dataset(root: Path, out: Path | None, opts: TrimOptions, *, dry_run: bool = False, in_place: bool = False,
                 overwrite: bool = False, compact: bool = False,
                 progress: rebuild.Progress | None = None) -> TrimResult:
    src = load(root)
    cuts = plan(src, opts)
    if dry_run:
        return TrimResult(src.root, cuts, None)
    args: dict[str, Any] = {k: v for k, v in asdict(opts).items() if v is not None}
    if compact:
        args["compact"] = True
    result = {"cut": {str(c.episode): [c.head, c.tail] for c in cuts if c.head or c.tail}}
    step = provenance.entry("trim", args, [provenance.dataset_ref(src.root, src.info, src.manifest)], result)
    keep = [rebuild.Keep(c.episode, c.head, c.frames - c.tail) for c in cuts]
    res = rebuild.build(src, out, rebuild.Plan(keep, compact=compact), step, in_place=in_place,
                        overwrite=overwrite, progress=progress)
    return TrimResult(src.root, cuts, res)
