"""Contact phases from the gate: approach / contact / release per frame, by hysteresis on g_t.

Pure numpy. One way, one place: `convert` and `tactool gate` store them in the dataset as
meta/tactool/phases.parquet (see tactool/dataset/phasefile.py); readers (`tactool stats`, the t-SNE labels,
curation) use tactool.dataset.phasefile.load.

Rule: contact starts when g rises to `on` and lasts until g falls below `off`; dips shorter than `min_gap_s`
are bridged and contact runs shorter than `min_contact_s` are dropped. Frames before the first contact are
approach, frames after a contact ends are release (until the next contact). g measures tactile *change*,
so a grasp held perfectly still reads as release: the phases describe tactile activity, not load.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

APPROACH, CONTACT, RELEASE = 0, 1, 2
PHASE_NAMES = ("approach", "contact", "release")
I8 = npt.NDArray[np.int8]


@dataclass(frozen=True)
class PhaseParams:
    on: float = 0.75
    off: float = 0.5
    min_gap_s: float = 0.3
    min_contact_s: float = 0.2
    fps: float = 30.0

    def __post_init__(self) -> None:
        if not self.off <= self.on:
            raise ValueError(f"phase thresholds: off ({self.off}) must not exceed on ({self.on})")
        if self.min_gap_s < 0 or self.min_contact_s < 0 or self.fps <= 0:
            raise ValueError("phase durations must be >= 0 and fps > 0")

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PhaseParams:
        """The inverse of to_dict; ValueError for an unknown key, a value that is not a number, or thresholds
        that do not hold."""
        from tactool.core.gate import number_fields

        return cls(**number_fields(cls, d))


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def contact_runs(g: npt.ArrayLike, params: PhaseParams = PhaseParams()) -> list[tuple[int, int]]:
    """[start, end) frame ranges of contact in one episode's gate sequence."""
    gv = np.asarray(g, dtype=np.float64).reshape(-1)
    active = np.zeros(len(gv), dtype=bool)
    on = False
    for t, x in enumerate(gv):
        on = bool(x >= params.on) if not on else bool(x >= params.off)
        active[t] = on
    runs = _runs(active)
    gap = round(params.min_gap_s * params.fps)
    merged: list[tuple[int, int]] = []
    for s, e in runs:
        if merged and s - merged[-1][1] < gap:
            merged[-1] = (merged[-1][0], e)
        else:
            merged.append((s, e))
    shortest = round(params.min_contact_s * params.fps)
    return [(s, e) for s, e in merged if e - s >= max(1, shortest)]


def segment(g: npt.ArrayLike, params: PhaseParams = PhaseParams()) -> I8:
    """Phase code per frame (APPROACH / CONTACT / RELEASE) for one episode."""
    n = np.asarray(g).reshape(-1).shape[0]
    out = np.full(n, APPROACH, dtype=np.int8)
    runs = contact_runs(g, params)
    for i, (s, e) in enumerate(runs):
        out[s:e] = CONTACT
        out[e:runs[i + 1][0] if i + 1 < len(runs) else n] = RELEASE
    return out


def onsets(phase: npt.ArrayLike) -> list[int]:
    """Frames where a contact run begins."""
    p = np.asarray(phase)
    is_c = p == CONTACT
    return np.flatnonzero(is_c & ~np.concatenate(([False], is_c[:-1]))).tolist()


def compute(episode_index: npt.NDArray[np.int64], gate: npt.NDArray[np.float64],
            params: PhaseParams = PhaseParams()) -> I8:
    """Phases for frames in (episode, frame) order, segmented per episode."""
    out = np.empty(len(gate), dtype=np.int8)
    bounds = np.flatnonzero(np.diff(episode_index)) + 1
    for s, e in zip(np.concatenate(([0], bounds)), np.concatenate((bounds, [len(gate)])), strict=True):
        out[s:e] = segment(gate[s:e], params)
    return out


