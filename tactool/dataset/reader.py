"""Reading tactool (and other) LeRobot datasets: metadata, tactool's sidecar files, column data."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.dataset.schema import CONTACT_GATE, CONTACT_RHO, MANIFEST, TACTOOL_META
from tactool.errors import DatasetError


def is_dataset(path: Path) -> bool:
    return (path / "meta" / "info.json").is_file()


def info(root: Path) -> dict[str, Any]:
    p = root / "meta" / "info.json"
    try:
        out: dict[str, Any] = json.loads(p.read_text())
    except (OSError, ValueError) as err:
        raise DatasetError(f"{p}: cannot read LeRobot info: {err}") from err
    return out


def manifest(root: Path) -> dict[str, Any] | None:
    p = root / MANIFEST
    return json.loads(p.read_text()) if p.is_file() else None


def episode_meta(root: Path) -> list[dict[str, Any]]:
    d = root / TACTOOL_META / "episodes"
    return [json.loads(p.read_text()) for p in sorted(d.glob("episode_*.json"))] if d.is_dir() else []


def read_columns(root: Path, columns: list[str]) -> dict[str, npt.NDArray[Any]]:
    """Non-image columns of every data file, concatenated in (episode, frame) order."""
    import pyarrow.parquet as pq

    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no data/*.parquet files")
    parts: dict[str, list[npt.NDArray[Any]]] = {c: [] for c in columns}
    for f in files:
        schema = pq.read_schema(f)
        cols = [c for c in columns if c in schema.names]
        table = pq.read_table(f, columns=cols)
        for c in cols:
            col = table.column(c).to_pylist()
            parts[c].append(np.asarray(col, dtype=np.float64 if c not in ("episode_index", "frame_index",
                                                                          "index", "task_index") else np.int64))
    return {c: np.concatenate(v) if v else np.zeros(0) for c, v in parts.items()}


def tasks(root: Path) -> list[str]:
    import pandas as pd

    p = root / "meta" / "tasks.parquet"
    if not p.is_file():
        return []
    df = pd.read_parquet(p)
    return [str(t) for t in df.index] if "task_index" in df.columns else [str(t) for t in df.iloc[:, 0]]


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
