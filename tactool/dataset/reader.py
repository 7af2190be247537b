"""Reading tactool (and other) LeRobot datasets: metadata, tactool's sidecar files, column data."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.dataset.layout import DATA_DIR, INDEX_COLUMNS
from tactool.dataset.meta import episode_record, episode_records, episodes_table, info, is_dataset, manifest, tasks
from tactool.dataset.schema import CONTACT_GATE, CONTACT_RHO
from tactool.errors import DatasetError

# the metadata readers live in tactool.dataset.meta; these names stay importable from here for a while
episode_meta_of, episode_meta = episode_record, episode_records
__all__ = ["data_files", "episode_meta", "episode_meta_of", "episodes_table", "float_features", "info",
           "is_dataset", "manifest", "read_columns", "summarize", "tasks"]


def _column_numpy(col: Any, name: str) -> npt.NDArray[Any]:
    """One Arrow column -> numpy: scalars as (N,), fixed-size lists as (N, n), without Python objects."""
    import pyarrow as pa

    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    if pa.types.is_fixed_size_list(arr.type):
        n = arr.type.list_size
        return np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=np.float64).reshape(-1, n)
    if pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        return np.asarray(arr.to_pylist(), dtype=np.float64)
    if pa.types.is_integer(arr.type):
        return np.asarray(arr.to_numpy(zero_copy_only=False), dtype=np.int64)
    if pa.types.is_floating(arr.type) or pa.types.is_boolean(arr.type):
        return np.asarray(arr.to_numpy(zero_copy_only=False), dtype=np.float64)
    raise DatasetError(f"column {name!r} of type {arr.type} is not numeric")


def data_files(root: Path) -> list[Path]:
    files = sorted((root / DATA_DIR).rglob("*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no {DATA_DIR}/*.parquet files")
    return files


def read_columns(root: Path, columns: list[str], episodes: list[int] | None = None) -> dict[str, npt.NDArray[Any]]:
    """Numeric non-image columns of the data files, concatenated in (episode, frame) order; `episodes`
    keeps only those episodes. A column that a file lacks is an error naming the file."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    want = list(dict.fromkeys([*columns, "episode_index", "frame_index"]))
    parts: dict[str, list[npt.NDArray[Any]]] = {c: [] for c in want}
    for f in data_files(root):
        names = pq.read_schema(f).names
        missing = [c for c in want if c not in names]
        if missing:
            raise DatasetError(f"{f}: no column {', '.join(missing)}")
        table = pq.read_table(f, columns=want)
        if episodes is not None:
            table = table.filter(pc.is_in(table.column("episode_index"), value_set=_int_array(episodes)))
        for c in want:
            parts[c].append(_column_numpy(table.column(c), c))
    out = {c: np.concatenate(v) for c, v in parts.items()}
    order = np.lexsort((out["frame_index"], out["episode_index"]))
    if np.any(np.diff(order) != 1):
        out = {c: v[order] for c, v in out.items()}
    return out


def _int_array(values: list[int]) -> Any:
    import pyarrow as pa

    return pa.array(values, type=pa.int64())


def float_features(inf: dict[str, Any]) -> dict[str, list[str]]:
    """Numeric per-frame features -> dimension names."""
    out: dict[str, list[str]] = {}
    for key, f in inf.get("features", {}).items():
        if key in INDEX_COLUMNS or f.get("dtype") not in ("float32", "float64", "int32", "int64", "bool"):
            continue
        n = int(np.prod(f.get("shape") or [1]))
        names = f.get("names")
        if isinstance(names, dict):  # lerobot's older {"motors": [...]} form
            names = next(iter(names.values()), None)
        out[key] = [str(x) for x in names] if isinstance(names, list) and len(names) == n else \
            [f"{key.rsplit('.', 1)[-1]}_{i}" for i in range(n)]
    return out


def summarize(root: Path) -> dict[str, Any]:
    """What `tactool inspect DATASET` shows."""
    inf = info(root)
    feats = inf.get("features", {})
    out: dict[str, Any] = {
        "path": str(root),
        "codebase_version": inf.get("codebase_version"),
        "robot_type": inf.get("robot_type"),
        "fps": inf.get("fps"),
        "episodes": inf.get("total_episodes"),
        "frames": inf.get("total_frames"),
        "duration_s": round(inf.get("total_frames", 0) / max(inf.get("fps", 30), 1), 3),
        "features": {k: {"dtype": v.get("dtype"), "shape": v.get("shape"), "names": v.get("names")}
                     for k, v in feats.items()},
        "tasks": tasks(root),
        "tactool": manifest(root) is not None,
    }
    if CONTACT_RHO in feats and CONTACT_GATE in feats:
        cols = read_columns(root, ["episode_index", "frame_index", CONTACT_RHO, CONTACT_GATE])
        rho = cols[CONTACT_RHO].reshape(-1)
        g = cols[CONTACT_GATE].reshape(-1)
        t1 = cols["frame_index"] >= 1
        r1 = rho[t1] if t1.any() else rho
        out["gate"] = {
            "rho_median": float(np.median(r1)), "rho_p90": float(np.percentile(r1, 90)),
            "rho_mean": float(r1.mean()), "rho_std": float(r1.std()),
            "gate_mean": float(g.mean()), "gate_above_0.5": float((g > 0.5).mean()),
        }
    man = manifest(root)
    if man is not None:
        out["manifest"] = {k: man.get(k) for k in ("tactool_version", "lerobot_version", "created_utc", "gate",
                                                   "action", "tactile_storage", "video")}
        out["manifest"]["sources"] = len(man.get("sources", []))
        out["manifest"]["rejected"] = len(man.get("rejected", []))
    return out
