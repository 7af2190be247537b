"""`tactool curate state`: contact (and force) values appended to observation.state of an existing dataset.

Stock lerobot policies (ACT, Diffusion, SmolVLA, pi0) read the state vector only, so this is how they see
contact. Only the state column changes: it is rewritten with tactool/dataset/edit.py (data files, its stats
recomputed with lerobot's functions), frames are hardlinked, nothing is re-encoded. `curate resize
--state-with` applies the same plan while it rebuilds a dataset.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.state_with import SOURCE_KEY, appended_names, extended
from tactool.curate.provenance import appended, dataset_ref, entry
from tactool.curate.source import Source, load
from tactool.dataset.layout import INFO
from tactool.dataset.schema import MANIFEST, STATE
from tactool.errors import DatasetError


@dataclass(frozen=True)
class StatePlan:
    items: tuple[str, ...]  # gate, rho, wrench, effort, in the order given
    old: list[str]  # the state's names before
    added: list[str]  # the names appended
    sources: list[str]  # the features the appended values come from, in item order

    @property
    def names(self) -> list[str]:
        return [*self.old, *self.added]

    @property
    def feature(self) -> dict[str, Any]:
        return {"dtype": "float32", "shape": [len(self.names)], "names": self.names}

    def values(self, cols: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.float32]:
        """The new state rows from the columns read (the old state and each source feature, same rows)."""
        return extended(np.asarray(cols[STATE], dtype=np.float32), self.items, {k: cols[k] for k in self.sources})


@dataclass
class StateResult:
    out: Path
    backup: Path | None
    episodes: int
    frames: int
    state_with: list[str]  # every item the state carries now, earlier steps' included
    added: list[str]
    state_names: list[str]


def plan(src: Source, items: Sequence[str]) -> StatePlan:
    """What appending `items` to the state of `src` means; DatasetError naming the dataset when a source
    feature is missing or the names are there already."""
    from tactool.dataset.reader import float_features

    feats = src.info["features"]
    if not items:
        raise DatasetError(f"{src.root}: nothing to append to {STATE} (name gate, rho, wrench or effort)")
    state = feats.get(STATE)
    if state is None:
        raise DatasetError(f"{src.root / INFO}: no {STATE} feature to append to")
    if state.get("dtype") != "float32" or len(state.get("shape") or ()) != 1:
        raise DatasetError(f"{src.root / INFO}: {STATE} is {state.get('dtype')} {state.get('shape')}; only a "
                           "float32 vector can be extended")
    missing = [f"{SOURCE_KEY[i]} (for {i})" for i in items if SOURCE_KEY[i] not in feats]
    if missing:
        raise DatasetError(f"{src.root}: the dataset has no {', '.join(missing)}; nothing written")
    names_of = float_features(src.info)
    old = names_of[STATE]
    added = appended_names(items, names_of)
    if there := [n for n in added if n in old]:
        earlier = src.manifest.get("state_with")
        raise DatasetError(f"{src.root}: {STATE} already has {', '.join(there)}"
                           + (f" (appended earlier: {', '.join(earlier)})" if earlier else "") + "; nothing written")
    return StatePlan(tuple(items), old, added, [SOURCE_KEY[i] for i in items])


def manifest_with(man: dict[str, Any], p: StatePlan) -> dict[str, Any]:
    """The manifest's account of the state after `p`: its names, and every item appended so far."""
    out = copy.deepcopy(man)
    out["state_names"] = p.names
    out["state_with"] = [*(man.get("state_with") or []), *p.items]
    return out


def state_dataset(root: Path, out: Path | None, items: Sequence[str], *, in_place: bool = False,
                  overwrite: bool = False) -> StateResult:
    """Write `root` with `items` appended to observation.state to `out` (or in place, keeping a backup)."""
    from tactool.dataset.edit import NewColumn, write_columns
    from tactool.dataset.reader import read_columns
    from tactool.files import dumps_json

    src = load(root)
    p = plan(src, items)
    cols = read_columns(src.root, [STATE, *p.sources])
    rows = p.values(cols)
    ei = cols["episode_index"].astype(np.int64)
    bounds = np.searchsorted(ei, np.arange(src.n + 1))
    values = {e: rows[bounds[e]:bounds[e + 1]] for e in range(src.n)}
    step = entry("state", {"with": list(p.items)}, [dataset_ref(src.root, src.info, src.manifest)],
                 {"added": p.added, "state_dim": [len(p.old), len(p.names)]})
    man = appended(manifest_with(src.manifest, p), step)
    res = write_columns(src.root, out, [NewColumn(STATE, p.feature, values)], in_place=in_place,
                        overwrite=overwrite, sidecars={MANIFEST: dumps_json(man).encode()}, tool="curate")
    return StateResult(res.out, res.backup, src.n, len(ei), list(man["state_with"]), p.added, p.names)
