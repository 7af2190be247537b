"""tactool's sidecars of a curated dataset: per-episode records renumbered (and cut), the manifest's sources
renumbered with the provenance entry added, and the contact phases recomputed from the written gate column."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.curate.provenance import appended
from tactool.curate.source import Source
from tactool.curate.videos import Span
from tactool.dataset.schema import CONTACT_GATE, EPISODE_META, MANIFEST

NS = 1_000_000_000


def write(src: Source, dst: Path, spans: list[Span], tasks: dict[int, str], records: dict[int, dict[str, Any]],
          rho: dict[int, npt.NDArray[np.float64]], step: dict[str, Any]) -> list[str]:
    """Write the sidecars into `dst`; returns notes for the user (episodes without a record)."""
    from tactool.dataset.assemble import write_phases
    from tactool.files import write_json
    notes = []
    params = src.gate_params()
    for s in spans:
        rec = src.meta.get(s.source)
        if rec is None:
            notes.append(f"episode {s.source} has no {EPISODE_META.format(index=s.source)}; none written")
            continue
        rec = copy.deepcopy(rec)
        rec["episode_index"] = s.new
        rec["task"] = tasks[s.new]
        rec.update(copy.deepcopy(records.get(s.source, {})))
        if s.start > 0 or s.stop < src.length(s.source):
            cut(rec, s, src.length(s.source), src.fps, rho.get(s.new), params)
        write_json(dst / EPISODE_META.format(index=s.new), rec)
    new_of = {s.source: s.new for s in spans}
    man = copy.deepcopy(src.manifest)
    if "sources" in man:
        kept = [{**x, "episode_index": new_of[int(x["episode_index"])]} for x in man["sources"]
                if int(x.get("episode_index", -1)) in new_of]
        man["sources"] = sorted(kept, key=lambda x: int(x["episode_index"]))
    write_json(dst / MANIFEST, appended(man, step))
    if CONTACT_GATE in src.info["features"]:
        write_phases(dst, src.phase_params())
    return notes


def cut(rec: dict[str, Any], s: Span, length: int, fps: float, rho: npt.NDArray[np.float64] | None,
        params: Any) -> None:
    """A record made to describe frames [start, stop) of its episode. Per-frame entries (sync skew, stream
    gaps) are sliced and re-based and the gate summary recomputed; the streams' message counts still describe
    the whole recording, which `trimmed` says."""
    from tactool.core.gate import gate

    before = rec.get("trimmed") or {}
    offset = int(before.get("from_frame", 0))
    rec["trimmed"] = {"from_frame": offset + s.start, "to_frame": offset + s.stop,
                      "source_length": int(before.get("source_length", length)),
                      "note": "stream message counts and drop estimates describe the whole recording"}
    rec["length"] = s.n
    rec["duration_s"] = s.n / fps
    if "grid_start_ns" in rec:
        rec["grid_start_ns"] = int(rec["grid_start_ns"]) + (s.start * NS) // round(fps)
    sync = rec.get("sync")
    if isinstance(sync, dict) and isinstance(sync.get("skew_ms"), list) and len(sync["skew_ms"]) == length:
        skew = np.asarray(sync["skew_ms"][s.start:s.stop], dtype=np.float64)
        sync.update(skew_ms=skew.tolist(), skew_ms_mean=float(skew.mean()),
                    skew_ms_p95=float(np.percentile(skew, 95)), skew_ms_max=float(skew.max()))
    for st in (rec.get("streams") or {}).values():
        if isinstance(st.get("gaps"), list):
            st["gaps"] = [[int(g[0]) - s.start, g[1]] for g in st["gaps"] if s.start <= int(g[0]) < s.stop]
    if rho is not None and len(rho) == s.n and isinstance(rec.get("gate"), dict):
        tail = rho[1:] if len(rho) > 1 else rho
        gv = gate(tail, params)  # over t >= 1, as the writer and the paper
        rec["gate"].update(rho_median=float(np.median(tail)), rho_p90=float(np.percentile(tail, 90)),
                           rho_mean=float(tail.mean()), gate_mean=float(gv.mean()),
                           gate_span=float((gv.max() - gv.min()) / (params.g_max - params.g_min)))
