"""The one reader of a dataset's metadata: lerobot's info.json, episodes table, tasks and stats, and
tactool's manifest and per-episode records, with the gate and phase parameters the manifest records.
Every error is a DatasetError naming the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tactool.core.gate import GateParams
from tactool.core.phases import PhaseParams
from tactool.dataset import layout
from tactool.errors import DatasetError


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read it: {err}") from err


def is_dataset(path: Path) -> bool:
    return (path / layout.INFO).is_file()


def info(root: Path, *, v3: bool = False) -> dict[str, Any]:
    """meta/info.json, checked to be an object with features; `v3` also requires codebase_version v3.0."""
    path = root / layout.INFO
    if not path.is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no {layout.INFO})")
    doc = read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("features"), dict):
        raise DatasetError(f"{path}: no features")
    if v3 and doc.get("codebase_version") != "v3.0":
        raise DatasetError(f"{path}: codebase_version {doc.get('codebase_version')!r}, expected 'v3.0'")
    return doc


def manifest(root: Path) -> dict[str, Any] | None:
    """tactool's manifest, or None for a dataset tactool did not write."""
    path = root / layout.MANIFEST
    if not path.is_file():
        return None
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not a JSON object")
    return doc


def require_manifest(root: Path, why: str) -> dict[str, Any]:
    """The manifest, or a DatasetError saying that `why` needs a dataset tactool wrote."""
    doc = manifest(root)
    if doc is None:
        raise DatasetError(f"{root}: {why} needs a tactool dataset ({layout.MANIFEST} is missing)")
    return doc


def episode_record(root: Path, index: int) -> dict[str, Any] | None:
    """One episode's tactool record, or None."""
    path = root / layout.episode_meta(index)
    if not path.is_file():
        return None
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not a JSON object")
    return doc


def episode_records(root: Path) -> list[dict[str, Any]]:
    """Every episode record tactool wrote, in episode order."""
    d = root / layout.EPISODE_META_DIR
    return [read_json(p) for p in sorted(d.glob("episode_*.json"))] if d.is_dir() else []


def episodes_table(root: Path) -> list[dict[str, Any]]:
    """meta/episodes without the per-episode stats columns, one dict per episode, by index."""
    import pyarrow.parquet as pq

    files = sorted((root / layout.EPISODES_DIR).rglob("*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no {layout.EPISODES_DIR}/*.parquet files")
    rows: list[dict[str, Any]] = []
    for f in files:
        try:
            names = [n for n in pq.read_schema(f).names if not n.startswith("stats/")]
            rows.extend(pq.read_table(f, columns=names).to_pylist())
        except Exception as err:  # pyarrow raises several types for a damaged file
            raise DatasetError(f"{f}: cannot read it: {err}") from err
    return sorted(rows, key=lambda r: int(r["episode_index"]))


def episode_lengths(root: Path) -> dict[int, int]:
    """episode_index -> length from meta/episodes (the dataset's own account of its episodes)."""
    import pyarrow.parquet as pq

    files = sorted((root / layout.EPISODES_DIR).rglob("*.parquet"))
    if not files:
        raise DatasetError(f"{root / layout.EPISODES_DIR}: no parquet files")
    lengths: dict[int, int] = {}
    for f in files:
        try:
            t = pq.read_table(f, columns=["episode_index", "length"])
        except Exception as err:
            raise DatasetError(f"{f}: cannot read episode_index/length: {err}") from err
        for e, n in zip(t["episode_index"].to_pylist(), t["length"].to_pylist(), strict=True):
            if int(e) in lengths:
                raise DatasetError(f"{f}: episode {e} is listed twice")
            lengths[int(e)] = int(n)
    if not lengths:
        raise DatasetError(f"{root / layout.EPISODES_DIR}: no episodes")
    return lengths


def tasks(root: Path) -> list[str]:
    """Task texts by task_index ([] when the dataset has no tasks file)."""
    import pandas as pd

    path = root / layout.TASKS
    if not path.is_file():
        return []
    df = pd.read_parquet(path)
    return [str(t) for t in df.index] if "task_index" in df.columns else [str(t) for t in df.iloc[:, 0]]


def stats(root: Path) -> dict[str, Any] | None:
    """meta/stats.json as lerobot loads it (numpy arrays), or None."""
    from lerobot.datasets.io_utils import load_stats

    if not (root / layout.STATS).is_file():
        return None
    try:
        out: dict[str, Any] | None = load_stats(root)
    except (OSError, ValueError) as err:
        raise DatasetError(f"{root / layout.STATS}: cannot read it: {err}") from err
    return out


def splits(root: Path, doc: dict[str, Any] | None = None) -> dict[str, list[int]]:
    """info.json's splits as episode indices (`doc`: info.json already read)."""
    doc = info(root) if doc is None else doc
    out: dict[str, list[int]] = {}
    for name, text in (doc.get("splits") or {}).items():
        try:
            out[str(name)] = layout.decode_split(str(text))
        except ValueError as err:
            raise DatasetError(f"{root / layout.INFO}: split {name!r} = {text!r}: {err}") from err
    return out


def split_episodes(root: Path, split: str | None) -> list[int] | None:
    """Episode indices of one split, None for all episodes (`split` None)."""
    if split is None:
        return None
    have = splits(root)
    if split not in have:
        raise DatasetError(f"{root}: no split {split!r} in {layout.INFO} (splits: {', '.join(have) or 'none'})")
    return have[split]


def gate_section(man: dict[str, Any] | None) -> dict[str, Any]:
    sec = (man or {}).get("gate")
    return sec if isinstance(sec, dict) else {}


def gate_params(man: dict[str, Any] | None, where: Path) -> GateParams | None:
    """The gate parameters a manifest records, None when it records none."""
    p = gate_section(man).get("params")
    if not p:
        return None
    try:
        return GateParams.from_dict(p)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{where / layout.MANIFEST}: gate params {p} are not gate parameters: {err}") from err


def gate_resize(man: dict[str, Any] | None) -> int | None:
    """The N of the N x N frames rho was computed on, None for raw frames."""
    res = gate_section(man).get("resolution")
    return None if res in (None, "raw") else int(str(res).split("x")[0])


def phase_params(man: dict[str, Any] | None, where: Path) -> PhaseParams | None:
    """The phase thresholds a manifest records, None when it records none."""
    p = gate_section(man).get("phases")
    if not isinstance(p, dict):
        return None
    try:
        return PhaseParams.from_dict(p)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{where / layout.MANIFEST}: phase thresholds {p} are not valid: {err}") from err
