"""Dataset statistics for the report: sizes and tasks, per-dimension distributions of the float features,
sync quality per stream (from tactool's per-episode metadata), tactile activity per episode, warnings.

Reads only parquet columns and JSON sidecars; images are decoded only for the few onset thumbnails.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core import phases as phases_mod
from tactool.core.roles import FEATURE_KEY, camera_keys, is_image_key, recognised
from tactool.dataset import phasefile as phases_io
from tactool.dataset.reader import episode_meta, episodes_table, float_features, info, manifest, read_columns
from tactool.dataset.schema import CONTACT_GATE, CONTACT_RHO, STATE
from tactool.stats.gatestats import gate_params, gate_span

F64 = npt.NDArray[np.float64]
HIST_BINS = 30


@dataclass(frozen=True)
class Thresholds:
    """When an episode earns a warning."""

    min_seconds: float = 2.0  # shorter episodes are "too_short"
    idle_m: float = 0.01  # end-effector range below this (and a still gripper) is "idle"
    gap_fraction: float = 0.05  # a stream with more grid frames beyond tolerance is "gaps"
    drop_fraction: float = 0.05  # a stream that lost more of its messages is "drops"
    skew_ms: float | None = None  # p95 skew above this is "bad_sync"; None: the dataset's sync tolerance


def dim_stats(x: F64) -> dict[str, Any]:
    finite = x[np.isfinite(x)]
    if finite.size == 0:
        return {"min": None, "max": None, "mean": None, "std": None, "q01": None, "q50": None, "q99": None,
                "hist": {"edges": [], "counts": []}, "nonfinite": int(x.size)}
    lo, hi = float(finite.min()), float(finite.max())
    counts, edges = np.histogram(finite, bins=HIST_BINS, range=(lo, hi) if hi > lo else (lo - 0.5, hi + 0.5))
    q01, q50, q99 = np.percentile(finite, [1, 50, 99])
    return {"min": lo, "max": hi, "mean": float(finite.mean()), "std": float(finite.std()),
            "q01": float(q01), "q50": float(q50), "q99": float(q99),
            "hist": {"edges": edges.tolist(), "counts": counts.tolist()}, "nonfinite": int(x.size - finite.size)}


def _segments(ei: npt.NDArray[np.int64]) -> list[tuple[int, int, int]]:
    bounds = np.flatnonzero(np.diff(ei)) + 1
    starts = np.concatenate(([0], bounds)).astype(int)
    ends = np.concatenate((bounds, [len(ei)])).astype(int)
    return [(int(ei[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True) if e > s]


def _sync(metas: list[dict[str, Any]]) -> dict[str, Any]:
    if not metas:
        return {"available": False, "streams": {}, "skew_ms": None}
    streams: dict[str, dict[str, Any]] = {}
    for m in metas:
        for role, q in (m.get("streams") or {}).items():
            s = streams.setdefault(role, {"topic": q.get("topic"), "episodes": 0, "messages": 0, "gaps": 0,
                                          "duplicated": 0, "dropped": 0, "skew_ms_p95": 0.0,
                                          "skew_ms_max": 0.0})
            s["episodes"] += 1
            s["messages"] += int(q.get("messages", 0))
            s["gaps"] += len(q.get("gaps") or [])
            s["duplicated"] += int(q.get("duplicated", 0))
            s["dropped"] += int(q.get("dropped", 0))
            # worst episode's p95 (older datasets lack it: their max stands in)
            s["skew_ms_p95"] = max(s["skew_ms_p95"], float(q.get("skew_ms_p95", q.get("max_abs_skew_ms", 0.0))))
            s["skew_ms_max"] = max(s["skew_ms_max"], float(q.get("max_abs_skew_ms", 0.0)))
    skews = [np.asarray((m.get("sync") or {}).get("skew_ms") or [], dtype=np.float64) for m in metas]
    pooled = np.concatenate(skews) if skews else np.zeros(0)
    skew = None
    if pooled.size:
        counts, edges = np.histogram(pooled, bins=HIST_BINS)
        skew = {"mean": float(pooled.mean()), "p50": float(np.median(pooled)),
                "p95": float(np.percentile(pooled, 95)), "max": float(pooled.max()),
                "hist": {"edges": edges.tolist(), "counts": counts.tolist()}}
    return {"available": True, "streams": streams, "skew_ms": skew}


def dataset_stats(root: Path, phase_params: phases_mod.PhaseParams | None = None,
                  thresholds: Thresholds = Thresholds()) -> dict[str, Any]:
    """The dataset_stats.json document (tactool/schemas/dataset-stats.schema.json)."""
    inf = info(root)
    fps = float(inf.get("fps", 30))
    feats = inf.get("features", {})
    eps = episodes_table(root)
    man = manifest(root)
    metas = {int(m["episode_index"]): m for m in episode_meta(root)}
    numeric = float_features(inf)
    cols = read_columns(root, list(numeric))
    segs = _segments(cols["episode_index"])
    has_gate = CONTACT_GATE in feats and CONTACT_RHO in feats

    ph = None
    ph_params = None
    ph_origin = None
    if has_gate:
        stored = phases_io.read(root)
        if stored is not None and (phase_params is None or phase_params == stored[1]) \
                and len(stored[0]["phase"]) == len(cols["episode_index"]):
            ph, ph_params, ph_origin = stored[0]["phase"], stored[1], "stored"
        else:  # from the gate column already read above
            ph_params = phase_params or phases_mod.PhaseParams()
            ph = phases_mod.compute(cols["episode_index"], cols[CONTACT_GATE].reshape(-1), ph_params)
            ph_origin = "computed"
    gparams = gate_params(root)[0]

    tol = thresholds.skew_ms
    if tol is None:
        tol = float(((man or {}).get("sync") or {}).get("image_tolerance_ms", 25.0))
    warnings: list[dict[str, Any]] = []
    images = [k for k in feats if is_image_key(k)]
    if images and set(images) <= set(FEATURE_KEY.values()):  # the standard rig's streams, some of them missing
        for r, k in FEATURE_KEY.items():
            if k not in feats:
                warnings.append({"episode_index": None, "kind": "missing_stream",
                                 "message": f"the dataset has no {k} ({r})"})
    if not camera_keys(feats):
        warnings.append({"episode_index": None, "kind": "missing_stream",
                         "message": "the dataset has no camera (observation.images.*)"})
    if not recognised(feats):
        warnings.append({"episode_index": None, "kind": "missing_stream",
                         "message": "the dataset has no tactile view (observation.tactile.*)"})

    task_of = {int(e["episode_index"]): str((e.get("tasks") or [""])[0]) for e in eps}
    state_names = numeric.get(STATE, [])
    ee_idx = [state_names.index(n) for n in ("ee_x", "ee_y", "ee_z") if n in state_names]
    grip_idx = state_names.index("gripper_width") if "gripper_width" in state_names else None

    rows: list[dict[str, Any]] = []
    for idx, s, e in segs:
        length = e - s
        meta = metas.get(idx, {})
        row: dict[str, Any] = {"episode_index": idx, "task": task_of.get(idx, meta.get("task", "")),
                               "length": length, "duration_s": length / fps, "success": meta.get("success"),
                               "operator": meta.get("operator"), "contact_fraction": None, "onsets": None,
                               "first_onset_s": None, "gate_time_mean": None, "gate_span": None,
                               "rho_median": None, "skew_ms_max": None, "gaps": None, "dropped": None,
                               "warnings": []}
        warn = row["warnings"]
        if length / fps < thresholds.min_seconds:
            warn.append(("too_short", f"{length / fps:.2f} s long (under {thresholds.min_seconds:g} s)"))
        if len(ee_idx) == 3:
            ee = cols[STATE][s:e][:, ee_idx]
            ee_range = float(np.max(np.ptp(ee, axis=0)))
            grip = float(np.ptp(cols[STATE][s:e][:, grip_idx])) if grip_idx is not None else 0.0
            if ee_range < thresholds.idle_m and grip < 1e-3:
                warn.append(("idle", f"the end effector moves {ee_range * 1000:.1f} mm and the gripper stays still"))
        if has_gate and ph is not None:
            g = cols[CONTACT_GATE][s:e].reshape(-1)
            p = ph[s:e]
            on = phases_mod.onsets(p)
            row.update(contact_fraction=float(np.mean(p == phases_mod.CONTACT)), onsets=len(on),
                       first_onset_s=on[0] / fps if on else None,
                       gate_time_mean=float(g[1:].mean()) if length > 1 else float(g.mean()),
                       gate_span=gate_span(g[1:] if length > 1 else g, gparams),
                       rho_median=float(np.median(cols[CONTACT_RHO][s:e].reshape(-1)[1:]))
                       if length > 1 else 0.0)
            if not on:
                warn.append(("no_contact", "no contact onset (the gate never rises above the contact threshold)"))
        if meta.get("streams"):
            qs = meta["streams"]
            row["skew_ms_max"] = float(max(q.get("max_abs_skew_ms", 0.0) for q in qs.values()))
            row["gaps"] = int(sum(len(q.get("gaps") or []) for q in qs.values()))
            row["dropped"] = int(sum(int(q.get("dropped", 0)) for q in qs.values()))
            for role, q in qs.items():
                n_gaps = len(q.get("gaps") or [])
                if n_gaps > thresholds.gap_fraction * length:
                    warn.append(("gaps", f"{role}: {n_gaps} of {length} frames beyond the sync tolerance"))
                msgs = max(int(q.get("messages", 0)), 1)
                if int(q.get("dropped", 0)) > thresholds.drop_fraction * msgs:
                    warn.append(("drops", f"{role}: {q['dropped']} of {msgs} messages dropped"))
                p95 = float(q.get("skew_ms_p95", 0.0))
                if p95 > tol:
                    warn.append(("bad_sync", f"{role}: skew p95 {p95:.1f} ms over the {tol:g} ms tolerance"))
        for kind, msg in warn:
            warnings.append({"episode_index": idx, "kind": kind, "message": f"episode {idx}: {msg}"})
        row["warnings"] = [k for k, _ in warn]
        rows.append(row)

    tasks: dict[str, dict[str, Any]] = {}
    for rec in rows:
        agg = tasks.setdefault(rec["task"], {"task": rec["task"], "episodes": 0, "frames": 0})
        agg["episodes"] += 1
        agg["frames"] += rec["length"]
    cf = [r["contact_fraction"] for r in rows if r["contact_fraction"] is not None]
    features = {k: {"dims": [{"name": n, **dim_stats(cols[k].reshape(len(cols[k]), -1)[:, i])}
                             for i, n in enumerate(names)]} for k, names in numeric.items()}
    return {
        "schema": "urn:tactool:schema:dataset-stats:1",
        "dataset": {"path": str(root), "codebase_version": inf.get("codebase_version"), "fps": inf.get("fps"),
                    "robot_type": inf.get("robot_type"), "episodes": len(rows),
                    "frames": int(sum(r["length"] for r in rows)),
                    "duration_s": float(sum(r["length"] for r in rows) / fps),
                    "tasks": list(tasks.values()), "tactool": man is not None,
                    "image_features": {k: str(v.get("dtype")) for k, v in feats.items()
                                       if v.get("dtype") in ("video", "image")}},
        "features": features,
        "sync": _sync(list(metas.values())),
        "tactile": {"available": has_gate, "phase_params": None if ph_params is None else ph_params.to_dict(),
                    "phases_origin": ph_origin,
                    "contact_fraction": {"mean": float(np.mean(cf)), "min": float(np.min(cf)),
                                         "max": float(np.max(cf))} if cf else None,
                    "onsets_total": int(sum(r["onsets"] or 0 for r in rows)),
                    "episodes_without_contact": int(sum(1 for r in rows if r["onsets"] == 0))},
        "episodes": rows,
        "warnings": warnings,
    }
