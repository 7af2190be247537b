"""The manifest's provenance: one entry per curation step, so a dataset says how it was made.

An entry is {op, args, time, tactool_version, inputs}; `inputs` names each dataset the step read (path,
episode and frame counts, a digest of its info.json, and for merge the inputs' own provenance), and `result`
holds what the step decided (which episodes were kept, what was cut). tactool/schemas/manifest.schema.json.
"""

from __future__ import annotations

import hashlib
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import tactool


def now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def dataset_ref(root: Path, info: dict[str, Any], manifest: dict[str, Any] | None) -> dict[str, Any]:
    """What identifies an input dataset: where it was, its size, and a digest of its info.json."""
    info_path = root / "meta" / "info.json"
    ref: dict[str, Any] = {
        "path": str(root.resolve()),
        "episodes": int(info.get("total_episodes", 0)),
        "frames": int(info.get("total_frames", 0)),
        "info_sha256": hashlib.sha256(info_path.read_bytes()).hexdigest() if info_path.is_file() else None,
    }
    if manifest is not None:
        ref["created_utc"] = manifest.get("created_utc")
    return ref


def entry(op: str, args: dict[str, Any], inputs: list[dict[str, Any]],
          result: dict[str, Any] | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"op": op, "args": args, "time": now_utc(), "tactool_version": tactool.__version__,
                           "inputs": inputs}
    if result is not None:
        out["result"] = result
    return out


def appended(manifest: dict[str, Any], step: dict[str, Any]) -> dict[str, Any]:
    """A copy of `manifest` with `step` added to its provenance."""
    return {**manifest, "provenance": [*manifest.get("provenance", []), step]}
