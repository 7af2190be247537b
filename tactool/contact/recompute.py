"""`tactool gate DATASET --out NEW`: (re)compute observation.contact.delta/rho/gate and the contact phases
of any LeRobot v3.0 dataset from its stored tactile frames; nothing else in the dataset changes.

Frames stored as images (PNG) are lossless, so the result equals rho at ingest. Frames stored as video
carry the codec's noise, which is of the order of rho itself: the manifest then says so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

import tactool
from tactool.contact.frames_rho import FrameTicker, dataset_deltas
from tactool.contact.views import check_views, resolve_views
from tactool.core import phases as phases_mod
from tactool.core.gate import REPEAT_RULE, GateParams, gate
from tactool.core.roles import is_taxels
from tactool.core.state_with import CONTACT_NAMES
from tactool.dataset import phasefile as phases_io
from tactool.dataset.edit import NewColumn, write_columns
from tactool.dataset.frames import storage
from tactool.dataset.reader import episodes_table, info, manifest, read_columns
from tactool.dataset.schema import CONTACT_DELTA, CONTACT_GATE, CONTACT_RHO, MANIFEST, PHASES, STATE
from tactool.errors import DatasetError
from tactool.files import jsonable

CODEC_NOTE = ("decoded video frames: the codec's frame-to-frame noise is part of rho "
              "(`tactool gate codec-error` measures how much)")


@dataclass(frozen=True)
class RegateOptions:
    views: dict[str, str] | None = None  # name -> tactile feature key; None: those the dataset has (views.py)
    params: GateParams = field(default_factory=GateParams)
    resize: int | None = None
    phases: phases_mod.PhaseParams = field(default_factory=phases_mod.PhaseParams)
    calibration: dict[str, Any] | None = None  # provenance of calibrated m, s (recorded in the manifest)
    in_place: bool = False
    overwrite: bool = False


@dataclass
class RegateResult:
    out: Path
    backup: Path | None
    storage: dict[str, str]
    codec_noise: bool
    episodes: int
    frames: int
    seconds: float
    rho_median: float
    gate_mean: float


def computed_from(kinds: dict[str, str]) -> str:
    return CODEC_NOTE if "video" in kinds.values() else "stored image frames (lossless)"


def gate_manifest(src: Path, opts: RegateOptions, views: dict[str, str], kinds: dict[str, str]) -> dict[str, Any]:
    """The source's manifest with the new gate section (and a history entry); a new one for datasets
    tactool did not write."""
    man = manifest(src)
    now = datetime.now(UTC).isoformat(timespec="seconds")
    section: dict[str, Any] = {
        "params": opts.params.to_dict(), "computed_from": computed_from(kinds),
        "resolution": "raw" if opts.resize is None else f"{opts.resize}x{opts.resize}",
        "features": dict(views), "repeats": REPEAT_RULE, "phases": opts.phases.to_dict(),
    }
    if opts.calibration is not None:
        section["calibration"] = opts.calibration
    entry = {"command": "gate", "utc": now, "tactool_version": tactool.__version__,
             "gate": {k: section[k] for k in ("params", "computed_from", "resolution")}}
    if man is None:
        return {"tactool_version": tactool.__version__, "created_utc": now, "origin": "gate", "gate": section,
                "history": [entry]}
    previous = man.get("gate")
    out = dict(man)
    out["gate"] = section
    out["history"] = [*man.get("history", []), {**entry, "replaced": previous}]
    return out


def recompute(src: Path, out: Path | None, opts: RegateOptions,
              progress: Callable[[int, int], None] | None = None) -> RegateResult:
    """Write a copy of `src` (or replace it, with a backup, when opts.in_place) with the gate recomputed."""
    import json

    started = time.perf_counter()
    inf = info(src)
    views = dict(opts.views) if opts.views else resolve_views(src, inf["features"])
    check_views(src, inf["features"], list(views.values()))
    kinds = {k: "values" if is_taxels(inf["features"][k]) else storage(src, k) for k in views.values()}
    eps = episodes_table(src)
    total = int(sum(int(e["length"]) for e in eps))
    tick = FrameTicker(total, progress)

    delta: dict[int, np.ndarray] = {}
    for ep in eps:
        d = dataset_deltas(src, list(views.values()), ep, opts.resize, tick)
        d[0] = 0.0  # rho_0 = 0 (the first frame of every episode)
        delta[int(ep["episode_index"])] = d
    rho = {i: d.max(axis=1, keepdims=True) for i, d in delta.items()}
    g = {i: gate(r, opts.params) for i, r in rho.items()}
    columns = [
        NewColumn(CONTACT_DELTA, {"dtype": "float32", "shape": [len(views)], "names": list(views)},
                  {i: d.astype(np.float32) for i, d in delta.items()}),
        NewColumn(CONTACT_RHO, {"dtype": "float32", "shape": [1], "names": ["rho"]},
                  {i: r.astype(np.float32) for i, r in rho.items()}),
        NewColumn(CONTACT_GATE, {"dtype": "float32", "shape": [1], "names": ["gate"]},
                  {i: x.astype(np.float32) for i, x in g.items()}),
    ]
    columns += _state_with_gate(src, inf["features"], rho, g)
    order = sorted(g)
    ei = np.concatenate([np.full(len(g[i]), i, dtype=np.int64) for i in order])
    fi = np.concatenate([np.arange(len(g[i]), dtype=np.int64) for i in order])
    # Phases from the float32 gate that lands in the parquet, so readers that recompute them agree.
    gv = np.concatenate([g[i].reshape(-1).astype(np.float32).astype(np.float64) for i in order])
    ph = phases_mod.compute(ei, gv, opts.phases)
    man = gate_manifest(src, opts, views, kinds)
    sidecars = {
        PHASES: phases_io.to_parquet_bytes(ei, fi, ph, opts.phases),
        MANIFEST: (json.dumps(jsonable(man), indent=1, allow_nan=False) + "\n").encode(),
    }
    if int(inf.get("total_frames", total)) != total:
        raise DatasetError(f"{src}: info.json counts {inf.get('total_frames')} frames, the episodes {total}")
    res = write_columns(src, out, columns, in_place=opts.in_place, overwrite=opts.overwrite, sidecars=sidecars)
    all_rho = np.concatenate([rho[i][1:, 0] for i in order])
    return RegateResult(res.out, res.backup, kinds, "video" in kinds.values(), len(order), total,
                        time.perf_counter() - started, float(np.median(all_rho)) if all_rho.size else 0.0,
                        float(gv.mean()))


def _state_with_gate(src: Path, features: dict[str, Any], rho: dict[int, np.ndarray],
                     g: dict[int, np.ndarray]) -> list[NewColumn]:
    """observation.state with its contact_gate / contact_rho entries (`--state-with`) set to the new values,
    so the state never disagrees with the gate columns; nothing when the state carries neither."""
    spec = features.get(STATE) or {}
    names = list(spec.get("names") or [])
    at = {item: names.index(n) for item, n in CONTACT_NAMES.items() if n in names}
    if not at:
        return []
    state = read_columns(src, [STATE], sorted(g))
    eps = state["episode_index"].reshape(-1)
    values = {}
    for i in sorted(g):
        rows = np.array(state[STATE][eps == i], dtype=np.float32)
        for item, col in at.items():
            rows[:, col] = (g if item == "gate" else rho)[i].reshape(-1)
        values[i] = rows
    return [NewColumn(STATE, {"dtype": "float32", "shape": [len(names)], "names": names}, values)]
