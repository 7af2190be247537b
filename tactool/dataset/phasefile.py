"""The contact phases sidecar, meta/tactool/phases.parquet: one row per frame (episode_index, frame_index,
phase: 0 approach, 1 contact, 2 release), the thresholds in the file's metadata. `load` computes the phases
from the gate column when a dataset has no sidecar or other thresholds are asked for."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.phases import PHASE_NAMES, PhaseParams, compute
from tactool.dataset.schema import CONTACT_GATE, PHASES
from tactool.errors import DatasetError
from tactool.files import write_bytes

I8 = npt.NDArray[np.int8]


def to_parquet_bytes(episode_index: npt.NDArray[np.int64], frame_index: npt.NDArray[np.int64], phase: I8,
                     params: PhaseParams) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({"episode_index": pa.array(episode_index, pa.int64()),
                      "frame_index": pa.array(frame_index, pa.int64()),
                      "phase": pa.array(phase, pa.int8())})
    table = table.replace_schema_metadata({"tactool.phases": json.dumps(
        {"params": params.to_dict(), "names": list(PHASE_NAMES)})})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return bytes(sink.getvalue().to_pybytes())


def write(path: Path, episode_index: npt.NDArray[np.int64], frame_index: npt.NDArray[np.int64], phase: I8,
          params: PhaseParams) -> None:
    write_bytes(path, to_parquet_bytes(episode_index, frame_index, phase, params))


def read(root: Path) -> tuple[dict[str, npt.NDArray[Any]], PhaseParams] | None:
    """The stored phases of a dataset, or None when it has none."""
    import pyarrow.parquet as pq

    p = root / PHASES
    if not p.is_file():
        return None
    try:
        table = pq.read_table(p)
        meta = json.loads((table.schema.metadata or {})[b"tactool.phases"])
        params = PhaseParams.from_dict(meta["params"])
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise DatasetError(f"{p}: not a tactool phases file: {err}") from err
    cols = {c: table.column(c).to_numpy() for c in ("episode_index", "frame_index", "phase")}
    return cols, params


def load(root: Path, params: PhaseParams | None = None) -> tuple[dict[str, npt.NDArray[Any]], PhaseParams, str]:
    """Phases of every frame: (columns, params, origin) with origin 'stored' or 'computed'.
    `params` None takes the stored file as it is (or the defaults when there is none)."""
    from tactool.dataset.reader import read_columns

    stored = read(root)
    if stored is not None and (params is None or params == stored[1]):
        return stored[0], stored[1], "stored"
    p = params or PhaseParams()
    cols = read_columns(root, [CONTACT_GATE])
    phase = compute(cols["episode_index"], cols[CONTACT_GATE].reshape(-1), p)
    return {"episode_index": cols["episode_index"], "frame_index": cols["frame_index"], "phase": phase}, p, "computed"
