"""Encoding a dataset's tactile frames into a LatentTable (through the latent cache), its parquet file, and
the labels a latent can be coloured or scored by: task, contact phase, episode, side, or any numeric
dataset feature (FEATURE, FEATURE[i] or FEATURE[name] for one value of a vector feature)."""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.errors import DatasetError, TactoolError
from tactool.files import atomic_path
from tactool.latent.base import F32, Encoder
from tactool.latent.cache import LatentCache, dataset_fingerprint
from tactool.latent.selection import episode_rows, frames_at, select_frames, tactile_keys

I64 = npt.NDArray[np.int64]
META_KEY = b"tactool.latents"
CHUNK = 64  # raw frames held at once per side while encoding


@dataclass
class LatentTable:
    """One row per (episode, frame, side), in (episode, side, frame) order. `labels` holds task and phase
    (names; '' where unknown) and gate (NaN where the dataset has none)."""

    episode_index: I64
    frame_index: I64
    side: npt.NDArray[np.str_]
    latents: F32  # (N, C, h, w)
    encoder_key: str
    dataset: str
    keys: dict[str, str] = field(default_factory=dict)  # side -> feature key
    labels: dict[str, npt.NDArray[Any]] = field(default_factory=dict)
    fingerprint: str = ""
    size: int = 0  # the encoder's input side
    computed: int = 0  # frames the encoder ran on in this call (the others came from the cache)

    def __len__(self) -> int:
        return len(self.episode_index)

    @property
    def latent_shape(self) -> tuple[int, ...]:
        return tuple(int(v) for v in self.latents.shape[1:])

    def flat(self) -> F32:
        """(N, C*h*w): what t-SNE and the separability metrics take."""
        return self.latents.reshape(len(self.latents), -1)


def _resolve_cache(cache: LatentCache | Path | str | bool | None, root: Path) -> LatentCache | None:
    if cache is None or cache is False:
        return None
    c = LatentCache() if cache is True else cache if isinstance(cache, LatentCache) else LatentCache(cache)
    croot, droot = c.root.resolve(), root.resolve()
    if croot == droot or droot in croot.parents:
        raise TactoolError(f"{c.root}: the latent cache must not be inside the dataset {root} (set TACTOOL_CACHE "
                           "elsewhere)")
    return c


def encode_dataset(root: Path | str, encoder: Encoder, *, sides: Sequence[str] = ("left", "right"),
                   episodes: Sequence[int] | None = None, every: int = 1, max_per_episode: int | None = None,
                   cache: LatentCache | Path | str | bool | None = True, keys: Mapping[str, str] | None = None,
                   progress: Callable[[int, int], None] | None = None) -> LatentTable:
    """Latents of the tactile frames selected (episodes, every `every`-th frame, at most `max_per_episode`
    per episode) of each side. `cache` True uses the default cache folder (see tactool.latent.cache), a
    path or LatentCache another, False/None none. `progress(done, total)` counts frames."""
    root = Path(root)
    feature = tactile_keys(root, sides, keys)
    rows = episode_rows(root, episodes)
    selection = {(int(r["episode_index"]), side): select_frames(int(r["length"]), every, max_per_episode)
                 for r in rows for side in feature}
    return _encode(root, encoder, feature, rows, selection, _resolve_cache(cache, root), progress)


def encode_like(table: LatentTable, root: Path | str, encoder: Encoder,
                cache: LatentCache | Path | str | bool | None = True,
                progress: Callable[[int, int], None] | None = None) -> LatentTable:
    """The same frames as `table` (episodes, sides, frame indices) through another encoder."""
    root = Path(root)
    sides = list(dict.fromkeys(table.side.tolist()))
    feature = tactile_keys(root, sides, table.keys or None)
    rows = episode_rows(root, sorted(set(table.episode_index.tolist())))
    selection = {(int(r["episode_index"]), s): table.frame_index[(table.episode_index == r["episode_index"])
                                                                   & (table.side == s)] for r in rows for s in sides}
    out = _encode(root, encoder, feature, rows, selection, _resolve_cache(cache, root), progress)
    out.labels = {k: v.copy() for k, v in table.labels.items()}
    return out


def _encode(root: Path, encoder: Encoder, feature: dict[str, str], rows: list[dict[str, Any]],
            selection: dict[tuple[int, str], I64], cache: LatentCache | None,
            progress: Callable[[int, int], None] | None) -> LatentTable:
    fp = dataset_fingerprint(root)
    total = int(sum(len(v) for v in selection.values()))
    done = computed = 0
    ep_parts: list[I64] = []
    fi_parts: list[I64] = []
    side_parts: list[npt.NDArray[np.str_]] = []
    lat_parts: list[F32] = []
    for row in rows:
        ep = int(row["episode_index"])
        for side, key in feature.items():
            want = np.unique(selection[(ep, side)])
            have = cache.get(fp, encoder.key, ep, key) if cache is not None else None
            got_i = have[0] if have is not None else np.zeros(0, np.int64)
            cached = np.isin(want, got_i)
            missing = want[~cached]
            done += int(cached.sum())
            new_i: list[I64] = []
            new_z: list[F32] = []
            for fi, frames in frames_at(root, key, row, missing, CHUNK):
                new_i.append(fi)
                new_z.append(encoder.encode(frames))
                computed += len(fi)
                done += len(fi)
                if progress is not None:
                    progress(done, total)
            if new_i and cache is not None:
                cache.put(fp, encoder.key, ep, key, np.concatenate(new_i), np.concatenate(new_z))
            idx = np.concatenate([got_i, *new_i]) if new_i else got_i
            parts = ([have[1]] if have is not None else []) + new_z
            if len(want) == 0 or not parts:
                continue
            lat = np.concatenate(parts)
            pos = {int(v): i for i, v in enumerate(idx.tolist())}
            lat_parts.append(lat[[pos[int(v)] for v in want.tolist()]])
            ep_parts.append(np.full(len(want), ep, np.int64))
            fi_parts.append(want)
            side_parts.append(np.full(len(want), side))
        if progress is not None:
            progress(done, total)
    if not lat_parts:
        raise DatasetError(f"{root}: no tactile frames selected")
    table = LatentTable(np.concatenate(ep_parts), np.concatenate(fi_parts), np.concatenate(side_parts),
                        np.concatenate(lat_parts).astype(np.float32, copy=False), encoder.key, str(root),
                        dict(feature), fingerprint=fp, size=int(encoder.size), computed=computed)
    table.labels = base_labels(root, table.episode_index, table.frame_index, rows)
    return table


def _lookup(ep: I64, fi: I64, src_ep: npt.NDArray[Any], src_fi: npt.NDArray[Any]) -> npt.NDArray[np.int64]:
    """Row of (ep, fi) in the source columns, -1 where absent."""
    key = {(int(a), int(b)): i for i, (a, b) in enumerate(zip(src_ep.tolist(), src_fi.tolist(), strict=True))}
    return np.asarray([key.get((int(a), int(b)), -1) for a, b in zip(ep.tolist(), fi.tolist(), strict=True)],
                      np.int64)


def base_labels(root: Path, ep: I64, fi: I64, rows: list[dict[str, Any]] | None = None) -> dict[str, npt.NDArray[Any]]:
    """task (the episode's first task), phase (name) and gate of each row; '' / NaN where the dataset
    does not say."""
    from tactool.core.phases import PHASE_NAMES
    from tactool.dataset.reader import info
    from tactool.dataset.schema import CONTACT_GATE

    rows = rows if rows is not None else episode_rows(root, sorted(set(ep.tolist())))
    task_of = {int(r["episode_index"]): str((r.get("tasks") or [""])[0]) for r in rows}
    out: dict[str, npt.NDArray[Any]] = {"task": np.asarray([task_of.get(int(e), "") for e in ep.tolist()])}
    phase = np.full(len(ep), "", dtype=object)
    try:
        from tactool.dataset.phasefile import load

        cols, _, _ = load(root)
        at = _lookup(ep, fi, cols["episode_index"], cols["frame_index"])
        names = np.asarray(PHASE_NAMES, dtype=object)
        phase[at >= 0] = names[np.asarray(cols["phase"], np.int64)[at[at >= 0]]]
    except DatasetError:
        pass  # no gate and no phases: the label is unknown
    out["phase"] = phase.astype(str)
    gate = np.full(len(ep), np.nan, np.float32)
    if CONTACT_GATE in info(root).get("features", {}):
        g = _feature_values(root, CONTACT_GATE, ep, fi)
        gate[:] = g.astype(np.float32)
    out["gate"] = gate
    return out


_INDEXED = re.compile(r"^(?P<key>.+)\[(?P<sub>[^\]]+)\]$")


def _feature_values(root: Path, spec: str, ep: I64, fi: I64) -> npt.NDArray[np.float64]:
    """One numeric value per row: FEATURE (one value per frame), FEATURE[i] or FEATURE[name]."""
    from tactool.dataset.reader import float_features, info, read_columns

    m = _INDEXED.match(spec)
    key, sub = (m["key"], m["sub"]) if m else (spec, None)
    numeric = float_features(info(root))
    if key not in numeric:
        raise DatasetError(f"{root}: no numeric feature {key!r} (numeric features: {', '.join(numeric)})")
    names = numeric[key]
    if sub is None:
        if len(names) != 1:
            raise DatasetError(f"{root}: feature {key!r} holds {len(names)} values; pick one as {key}[i] "
                               f"(0..{len(names) - 1}) or {key}[name] ({', '.join(names)})")
        col = 0
    elif sub.isdigit() and int(sub) < len(names):
        col = int(sub)
    elif sub in names:
        col = names.index(sub)
    else:
        raise DatasetError(f"{root}: {key!r} has no value {sub!r} (0..{len(names) - 1} or {', '.join(names)})")
    cols = read_columns(root, [key], sorted(set(ep.tolist())))
    vals = cols[key].reshape(len(cols[key]), -1)[:, col]
    at = _lookup(ep, fi, cols["episode_index"], cols["frame_index"])
    out = np.full(len(ep), np.nan)
    out[at >= 0] = vals[at[at >= 0]]
    return out


def label_values(table: LatentTable, root: Path | str, label: str) -> npt.NDArray[Any]:
    """The label of every row: 'task' and 'phase' (names), 'episode' (index), 'side', or a numeric
    dataset feature (floats; `quantile_bins` turns them into classes for the classification metrics)."""
    root = Path(root)
    if label in ("task", "phase") and label in table.labels:
        return table.labels[label]
    if label in ("task", "phase"):
        return base_labels(root, table.episode_index, table.frame_index)[label]
    if label == "episode":
        return table.episode_index.copy()
    if label == "side":
        return table.side.copy()
    return _feature_values(root, label, table.episode_index, table.frame_index)


def quantile_bins(values: npt.ArrayLike, bins: int = 4) -> npt.NDArray[np.str_]:
    """Numeric values -> `bins` quantile classes named by their range, e.g. 'q1 [0.15, 0.42)'; NaN -> ''.
    Ties at a quantile make fewer, larger classes rather than empty ones."""
    v = np.asarray(values, np.float64)
    out = np.full(len(v), "", dtype=object)
    ok = np.isfinite(v)
    if not ok.any():
        return out.astype(str)
    edges = np.unique(np.quantile(v[ok], np.linspace(0.0, 1.0, bins + 1)))
    cls = np.clip(np.searchsorted(edges, v[ok], side="right") - 1, 0, max(0, len(edges) - 2))
    names = [f"q{i + 1} [{edges[i]:.3g}, {edges[min(i + 1, len(edges) - 1)]:.3g}"
             f"{']' if i == len(edges) - 2 else ')'}" for i in range(max(1, len(edges) - 1))]
    out[ok] = np.asarray(names, dtype=object)[cls]
    return out.astype(str)


def write_latents(table: LatentTable, path: Path | str) -> Path:
    """Parquet: episode_index, frame_index, side, latent (list<float32>, flattened C*h*w), task, phase,
    gate; the latent shape, encoder key, dataset path, fingerprint and feature keys in the schema metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    flat = table.flat()
    n, d = flat.shape
    offsets = pa.array(np.arange(0, n * d + 1, d, dtype=np.int32) if n * d < 2**31 else
                       np.arange(0, n * d + 1, d, dtype=np.int64))
    values = pa.array(flat.reshape(-1), pa.float32())
    latent = (pa.ListArray if offsets.type == pa.int32() else pa.LargeListArray).from_arrays(offsets, values)
    cols: dict[str, Any] = {"episode_index": pa.array(table.episode_index, pa.int64()),
                            "frame_index": pa.array(table.frame_index, pa.int64()),
                            "side": pa.array(table.side.astype(str).tolist(), pa.string()), "latent": latent}
    for name, vals in table.labels.items():
        arr = np.asarray(vals)
        cols[name] = pa.array(arr.astype(np.float32), pa.float32()) if arr.dtype.kind == "f" else \
            pa.array(arr.astype(str).tolist(), pa.string())
    meta = {"shape": list(table.latent_shape), "encoder_key": table.encoder_key, "dataset": table.dataset,
            "fingerprint": table.fingerprint, "size": table.size, "keys": table.keys,
            "labels": list(table.labels)}
    pt = pa.table(cols).replace_schema_metadata({META_KEY: json.dumps(meta)})
    with atomic_path(p) as tmp:
        pq.write_table(pt, tmp)
    return p


def read_latents(path: Path | str) -> LatentTable:
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        pt = pq.read_table(p)
        meta = json.loads((pt.schema.metadata or {})[META_KEY])
        shape = tuple(int(v) for v in meta["shape"])
        n = pt.num_rows
        flat = np.asarray(pt.column("latent").combine_chunks().flatten().to_numpy(zero_copy_only=False),
                          np.float32)
        latents = flat.reshape(n, *shape)
        labels: dict[str, npt.NDArray[Any]] = {}
        for name in meta.get("labels", []):
            col = pt.column(name)
            labels[name] = (np.asarray(col.to_numpy(zero_copy_only=False), np.float32)
                            if str(col.type).startswith("float") else np.asarray(col.to_pylist(), dtype=str))
        return LatentTable(np.asarray(pt.column("episode_index").to_numpy(), np.int64),
                           np.asarray(pt.column("frame_index").to_numpy(), np.int64),
                           np.asarray(pt.column("side").to_pylist(), dtype=str), latents,
                           str(meta["encoder_key"]), str(meta["dataset"]), dict(meta.get("keys", {})), labels,
                           str(meta.get("fingerprint", "")), int(meta.get("size", 0)))
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise DatasetError(f"{p}: not a tactool latents file: {err}") from err
