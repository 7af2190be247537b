"""A dataset as curation reads it: lerobot's metadata, tactool's sidecars, and per-episode facts.

Curation needs a tactool dataset (meta/tactool/manifest.json): that is where each step records its
provenance. The facts `filter` and `trim` decide on come from what the dataset already records: lengths from
meta/episodes, sync gaps and stream records from meta/tactool/episodes/, the gate column and its phase
thresholds from the data and meta/tactool/phases.parquet.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.gate import GateParams
from tactool.core.phases import PhaseParams
from tactool.dataset import meta
from tactool.dataset.layout import INFO
from tactool.dataset.schema import CONTACT_GATE, EPISODE_META, MANIFEST
from tactool.errors import DatasetError


@dataclass
class Source:
    root: Path
    info: dict[str, Any]
    manifest: dict[str, Any]
    episodes: list[dict[str, Any]]  # meta/episodes rows (no stats columns), index i is episode i
    meta: dict[int, dict[str, Any]] = field(default_factory=dict)  # tactool's per-episode records

    @property
    def fps(self) -> float:
        return float(self.info.get("fps", 30))

    @property
    def n(self) -> int:
        return len(self.episodes)

    def length(self, e: int) -> int:
        return int(self.episodes[e]["length"])

    def task(self, e: int) -> str:
        tasks = self.episodes[e].get("tasks") or []
        return str(tasks[0]) if len(tasks) else ""

    def meta_of(self, e: int, why: str) -> dict[str, Any]:
        m = self.meta.get(e)
        if m is None:
            raise DatasetError(f"{self.root / EPISODE_META.format(index=e)}: missing; {why} needs it")
        return m

    def phase_params(self) -> PhaseParams:
        from tactool.dataset import phasefile as phases_io

        stored = phases_io.read(self.root)
        if stored is not None:
            return stored[1]
        return meta.phase_params(self.manifest, self.root) or PhaseParams()

    def gate_params(self) -> GateParams:
        """The parameters the dataset's gate column was computed with (the paper's when it records none)."""
        return meta.gate_params(self.manifest, self.root) or GateParams()

    def video_keys(self) -> list[str]:
        return [k for k, f in self.info["features"].items() if f.get("dtype") == "video"]

    def image_keys(self) -> list[str]:
        return [k for k, f in self.info["features"].items() if f.get("dtype") == "image"]


def load(root: Path) -> Source:
    """Read a tactool LeRobot v3.0 dataset's metadata; DatasetError naming the file when it is not one."""
    from tactool.dataset.reader import episodes_table

    root = Path(root)
    if not (root / INFO).is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no {INFO})")
    info = _read_json(root / INFO)
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise DatasetError(f"{root / INFO}: no features")
    if info.get("codebase_version") != "v3.0":
        raise DatasetError(f"{root / INFO}: codebase_version {info.get('codebase_version')!r}, expected 'v3.0'")
    if not (root / MANIFEST).is_file():
        raise DatasetError(f"{root}: not a tactool dataset ({MANIFEST} is missing); curation records its "
                           "provenance there (`tactool gate` gives any LeRobot dataset one)")
    manifest = _read_json(root / MANIFEST)
    if not isinstance(manifest, dict):
        raise DatasetError(f"{root / MANIFEST}: not a JSON object")
    rows = episodes_table(root)
    idx = [int(r["episode_index"]) for r in rows]
    if idx != list(range(len(rows))):
        raise DatasetError(f"{root}/meta/episodes: episode indices are not 0..{len(rows) - 1}")
    if len(rows) != int(info.get("total_episodes", -1)):
        raise DatasetError(f"{root / INFO}: total_episodes {info.get('total_episodes')}, meta/episodes lists "
                           f"{len(rows)}")
    meta = {}
    for e in range(len(rows)):
        p = root / EPISODE_META.format(index=e)
        if p.is_file():
            m = _read_json(p)
            if not isinstance(m, dict):
                raise DatasetError(f"{p}: not a JSON object")
            meta[e] = m
    return Source(root, info, manifest, rows, meta)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read it: {err}") from err


def parse_episodes(text: str, n: int, where: Path, option: str) -> list[int]:
    """The one episode syntax (tactool.core.selection: '0,3,5-9', '2:5') -> sorted unique indices, each
    checked against the dataset's `n` episodes."""
    from tactool.core.selection import parse_episodes as parse

    try:
        out = parse(text)
    except ValueError as err:
        raise DatasetError(f"{where}: {option} {text!r}: {err}") from err
    bad = [e for e in out if e >= n]
    if bad:
        raise DatasetError(f"{where}: {option}: episode {bad[0]} does not exist (the dataset has episodes "
                           f"0..{n - 1})")
    return out


def sync_quality(record: dict[str, Any], length: int) -> float:
    """Share of the episode's frames at which every image stream had a message within the sync tolerance
    (frames listed in no stream's `gaps`); 1.0 is a perfectly synced episode."""
    bad: set[int] = set()
    for s in (record.get("streams") or {}).values():
        for g in s.get("gaps") or []:
            bad.add(int(g[0]))
    return 1.0 - len(bad) / max(length, 1)


def present_streams(record: dict[str, Any]) -> set[str]:
    """Roles the episode's log really had: mapped to a topic, and for image streams with messages."""
    roles = {r for r, t in ((record.get("mapping") or {}).get("roles") or {}).items() if t}
    for r, s in (record.get("streams") or {}).items():
        if int(s.get("messages", 0)) > 0:
            roles.add(r)
        else:
            roles.discard(r)
    return roles


def gate_by_episode(src: Source) -> dict[int, npt.NDArray[np.float64]]:
    """The stored gate column of every episode; empty when the dataset has none."""
    from tactool.dataset.reader import read_columns

    if CONTACT_GATE not in src.info["features"]:
        return {}
    cols = read_columns(src.root, [CONTACT_GATE])
    ei = cols["episode_index"].astype(np.int64)
    g = cols[CONTACT_GATE].reshape(len(ei), -1)[:, 0]
    bounds = np.searchsorted(ei, np.arange(src.n + 1))
    return {e: g[bounds[e]:bounds[e + 1]] for e in range(src.n)}
