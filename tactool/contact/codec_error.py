"""`tactool gate codec-error`: how far rho from the dataset's stored (decoded) tactile frames lies from rho
on the raw frames, per frame, and how often that moves the gate by more than 0.05.

The raw frames come from the source logs the manifest lists (same mapping and sync, so the same grid; their
sha256 is checked) or from a lossless copy of the dataset (`--reference`, e.g. converted with
--tactile-storage image).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.contact.frames_rho import FrameTicker, dataset_deltas, source_deltas
from tactool.core.gate import GateParams, gate
from tactool.dataset.frames import storage
from tactool.dataset.reader import episodes_table, info, manifest
from tactool.errors import DatasetError

F64 = npt.NDArray[np.float64]
GATE_MOVE = 0.05


def _dist(x: F64) -> dict[str, float]:
    if x.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "p99": float("nan"), "max": float("nan"),
                "mean": float("nan")}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
            "p99": float(np.percentile(x, 99)), "max": float(x.max()), "mean": float(x.mean())}


def compare(decoded: dict[int, F64], raw: dict[int, F64], params: GateParams) -> dict[str, Any]:
    """Both: episode_index -> rho (T,). Statistics over t >= 1."""
    rows = []
    parts: dict[str, list[F64]] = {"err": [], "signed": [], "dg": [], "raw": [], "dec": []}
    for i in sorted(decoded):
        d, r = decoded[i][1:], raw[i][1:]
        if d.shape != r.shape:
            raise DatasetError(f"episode {i}: {len(d) + 1} decoded frames against {len(r) + 1} raw ones")
        dg = np.abs(gate(d, params) - gate(r, params))
        err = np.abs(d - r)
        parts["err"].append(err)
        parts["signed"].append(d - r)
        parts["dg"].append(dg)
        parts["raw"].append(r)
        parts["dec"].append(d)
        rows.append({"episode_index": i, "frames": int(d.size),
                     "abs_error_median": float(np.median(err)) if err.size else float("nan"),
                     "gate_moved_share": float(np.mean(dg > GATE_MOVE)) if dg.size else float("nan")})
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
    raw_med = float(np.median(cat["raw"])) if cat["raw"].size else float("nan")
    return {
        "frames": int(cat["err"].size),
        "rho_raw": _dist(cat["raw"]),
        "rho_decoded": _dist(cat["dec"]),
        "abs_error": _dist(cat["err"]),
        "signed_error_mean": float(cat["signed"].mean()) if cat["signed"].size else float("nan"),
        "abs_error_median_over_raw_median": float(np.median(cat["err"])) / raw_med if raw_med > 0 else None,
        "gate_abs_change": _dist(cat["dg"]),
        "gate_moved_share": float(np.mean(cat["dg"] > GATE_MOVE)) if cat["dg"].size else float("nan"),
        "gate_move_threshold": GATE_MOVE,
        "episodes": rows,
    }


def codec_error(root: Path, views: dict[str, str], params: GateParams, resize: int | None = None,
                reference: Path | None = None, episodes: list[int] | None = None,
                progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """The codec-error report for `root` against the raw frames (source logs, or `reference`)."""
    eps = [e for e in episodes_table(root) if episodes is None or int(e["episode_index"]) in episodes]
    if not eps:
        raise DatasetError(f"{root}: no episode selected")
    keys = list(views.values())
    kinds = {k: storage(root, k) for k in keys}
    man = manifest(root)
    if reference is None and (man is None or not man.get("sources")):
        raise DatasetError(f"{root}: no source logs recorded (not converted by tactool); "
                           "give a lossless copy with --reference DATASET")
    ref_eps: dict[int, dict[str, Any]] = {}
    if reference is not None:
        for k in keys:
            if storage(reference, k) != "image":
                raise DatasetError(f"{reference}: {k} is stored as video, not lossless; convert the logs with "
                                   "--tactile-storage image for a reference")
        ref_eps = {int(e["episode_index"]): e for e in episodes_table(reference)}
    tick = FrameTicker(int(sum(int(e["length"]) for e in eps)), progress)

    decoded: dict[int, F64] = {}
    raw: dict[int, F64] = {}
    for ep in eps:
        i = int(ep["episode_index"])
        decoded[i] = dataset_deltas(root, keys, ep, resize, tick).max(axis=1)
        if reference is not None:
            if i not in ref_eps or int(ref_eps[i]["length"]) != int(ep["length"]):
                raise DatasetError(f"{reference}: episode {i} is missing or of another length than in {root}")
            raw[i] = dataset_deltas(reference, keys, ref_eps[i], resize).max(axis=1)
        else:
            assert man is not None
            raw[i] = source_deltas(man, i, resize).max(axis=1)
        decoded[i][0] = raw[i][0] = 0.0
    vid = info(root)["features"].get(keys[0], {}).get("info", {})
    out = {
        "dataset": str(root), "reference": str(reference) if reference else "source logs (manifest)",
        "features": dict(views), "storage": kinds,
        "codec": {"codec": vid.get("video.codec"), "pix_fmt": vid.get("video.pix_fmt"), "crf": vid.get("video.crf")}
        if kinds[keys[0]] == "video" else None,
        "resolution": "raw" if resize is None else f"{resize}x{resize}",
        "params": params.to_dict(),
        **compare(decoded, raw, params),
    }
    return out
