"""Gate parameter files (tactool/schemas/gate-params.schema.json), written by `tactool gate calibrate --write` and
read by `tactool gate --params` and `tactool convert --gate-params`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tactool.core.gate import GateParams
from tactool.errors import TactoolError

SCHEMA_ID = "urn:tactool:schema:gate-params:1"
KEYS = ("m", "s", "k", "eps", "g_min", "g_max")


def write_params_file(path: Path, params: GateParams, calibration: dict[str, Any]) -> None:
    from tactool.files import write_json

    write_json(path, {"schema": SCHEMA_ID, "params": params.to_dict(), "calibration": calibration})


def load_params_file(path: Path) -> tuple[GateParams, dict[str, Any] | None]:
    """(params, calibration provenance) from a gate parameter file; TactoolError naming the file."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise TactoolError(f"{path}: cannot read gate parameters: {err}") from err
    p = doc.get("params") if isinstance(doc, dict) else None
    if not isinstance(p, dict):
        raise TactoolError(f"{path}: no \"params\" object (expected a file from `tactool gate calibrate --write`)")
    unknown = sorted(set(p) - set(KEYS))
    bad = [k for k in KEYS if k in p and not isinstance(p[k], int | float)]
    if unknown or bad:
        raise TactoolError(f"{path}: params: " + "; ".join(
            [f"unknown key {k!r}" for k in unknown] + [f"{k} is not a number" for k in bad]))
    params = GateParams.from_dict(p)
    validate(params, str(path))
    cal = doc.get("calibration")
    return params, {**cal, "file": str(path)} if isinstance(cal, dict) else {"method": "file", "file": str(path)}


def validate(p: GateParams, where: str = "gate parameters") -> None:
    problems = []
    if p.s + p.eps <= 0:
        problems.append("s + eps must be > 0")
    if p.k <= 0:
        problems.append("k must be > 0")
    if not p.g_min < p.g_max:
        problems.append("g_min must be below g_max")
    if problems:
        raise TactoolError(f"{where}: " + "; ".join(problems))
