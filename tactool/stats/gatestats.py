"""The paper's gate statistics (appendix "Contact Gate Statistics") for any LeRobot dataset with rho/gate.

Everything is over timesteps t >= 1 (rho_0 = 0 by definition would bias every statistic): pooled rho
{count, median, p90, mean, std, cv = std/mean}; per episode the span of g as a fraction of [g_min, g_max]
and its time average (1/T) sum_t g_t; the same per task. std is the population std (ddof 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import numpy.typing as npt

from tactool.core.gate import GateParams
from tactool.dataset import meta
from tactool.dataset.reader import episodes_table, manifest, read_columns
from tactool.dataset.schema import CONTACT_GATE, CONTACT_RHO
from tactool.errors import DatasetError

F64 = npt.NDArray[np.float64]


class RhoStats(TypedDict):
    count: int
    median: float
    p90: float
    mean: float
    std: float
    cv: float


@dataclass(frozen=True)
class EpisodeGate:
    episode_index: int
    task: str
    rho: F64  # (T,)
    gate: F64  # (T,)


def rho_stats(rho: npt.ArrayLike) -> RhoStats:
    r = np.asarray(rho, dtype=np.float64).reshape(-1)
    if r.size == 0:
        return {"count": 0, "median": float("nan"), "p90": float("nan"), "mean": float("nan"),
                "std": float("nan"), "cv": float("nan")}
    mean = float(r.mean())
    std = float(r.std())
    return {"count": int(r.size), "median": float(np.median(r)), "p90": float(np.percentile(r, 90)),
            "mean": mean, "std": std, "cv": std / mean if mean > 0 else float("nan")}


def gate_span(g: npt.ArrayLike, params: GateParams) -> float:
    gv = np.asarray(g, dtype=np.float64)
    return float((gv.max() - gv.min()) / (params.g_max - params.g_min)) if gv.size else float("nan")


def gate_params(root: Path) -> tuple[GateParams, str]:
    """The parameters the dataset's gate column was computed with: its manifest's, else the paper's."""
    params = meta.gate_params(manifest(root), root)
    return (params, "manifest") if params is not None else (GateParams(), "paper defaults (the dataset records none)")


def load_episodes(root: Path, episodes: list[int] | None = None) -> list[EpisodeGate]:
    """rho and g of each episode, from the dataset's columns."""
    from tactool.dataset.reader import info

    feats = info(root).get("features", {})
    if CONTACT_RHO not in feats or CONTACT_GATE not in feats:
        raise DatasetError(f"{root}: no {CONTACT_RHO}/{CONTACT_GATE}; add them with "
                           f"`tactool gate {root} --out NEW_DATASET`")
    cols = read_columns(root, [CONTACT_RHO, CONTACT_GATE], episodes)
    tasks = _episode_tasks(root)
    ei = cols["episode_index"]
    out: list[EpisodeGate] = []
    bounds = np.flatnonzero(np.diff(ei)) + 1
    for s, e in zip(np.concatenate(([0], bounds)), np.concatenate((bounds, [len(ei)])), strict=True):
        if e <= s:
            continue
        idx = int(ei[s])
        out.append(EpisodeGate(idx, tasks.get(idx, ""), cols[CONTACT_RHO][s:e].reshape(-1),
                               cols[CONTACT_GATE][s:e].reshape(-1)))
    return out


def _episode_tasks(root: Path) -> dict[int, str]:
    out: dict[int, str] = {}
    for row in episodes_table(root):
        t = row.get("tasks") or []
        out[int(row["episode_index"])] = str(t[0]) if len(t) else ""
    return out


def sample_episodes(indices: list[int], k: int | None, seed: int) -> list[int]:
    """k distinct episodes drawn uniformly with numpy's default_rng(seed), sorted; all when k is None."""
    if k is None or k >= len(indices):
        return sorted(indices)
    if k < 1:
        raise ValueError("--sample must be at least 1")
    rng = np.random.default_rng(seed)
    return sorted(int(i) for i in rng.choice(np.asarray(sorted(indices)), size=k, replace=False))


def episode_row(ep: EpisodeGate, params: GateParams) -> dict[str, Any]:
    r, g = ep.rho[1:], ep.gate[1:]
    return {"episode_index": ep.episode_index, "task": ep.task, "length": len(ep.rho),
            "gate_span": gate_span(g, params), "gate_time_mean": float(g.mean()) if g.size else float("nan"),
            "rho_median": float(np.median(r)) if r.size else float("nan"),
            "rho_p90": float(np.percentile(r, 90)) if r.size else float("nan")}


def gate_stats(eps: list[EpisodeGate], params: GateParams, sample: int | None = None, seed: int = 0,
               params_source: str = "manifest") -> dict[str, Any]:
    """The gate_stats.json document (tactool/schemas/gate-stats.schema.json)."""
    chosen = set(sample_episodes([e.episode_index for e in eps], sample, seed))
    used = [e for e in eps if e.episode_index in chosen]
    if not used:
        raise DatasetError("no episode to compute gate statistics over")
    rows = [episode_row(e, params) for e in used]
    tasks: dict[str, list[int]] = {}
    for i, e in enumerate(used):
        tasks.setdefault(e.task, []).append(i)
    per_task = []
    for task, idx in tasks.items():
        tm = [rows[i]["gate_time_mean"] for i in idx]
        per_task.append({
            "task": task, "episodes": len(idx),
            "rho": rho_stats(np.concatenate([used[i].rho[1:] for i in idx])),
            "gate_span_mean": float(np.mean([rows[i]["gate_span"] for i in idx])),
            "gate_time_mean_min": float(np.min(tm)), "gate_time_mean_max": float(np.max(tm)),
        })
    spans = [r["gate_span"] for r in rows]
    tmeans = [r["gate_time_mean"] for r in rows]
    return {
        "schema": "urn:tactool:schema:gate-stats:1",
        "params": params.to_dict(),
        "params_source": params_source,
        "sample": {"k": sample, "seed": seed if sample is not None else None,
                   "episodes": sorted(chosen)},
        "rho": rho_stats(np.concatenate([e.rho[1:] for e in used])),
        "gate": {"span_mean": float(np.mean(spans)), "time_mean_min": float(np.min(tmeans)),
                 "time_mean_max": float(np.max(tmeans)), "above_half": float(np.mean(
                     np.concatenate([e.gate[1:] for e in used]) > 0.5))},
        "episodes": rows,
        "tasks": per_task,
    }
