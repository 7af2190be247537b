"""Replace or add per-frame float columns in an existing LeRobot v3.0 dataset, writing a new dataset.

Only the files that must change are rewritten: the data parquet files (new columns, refreshed `huggingface`
schema metadata), the episode metadata parquet files (per-episode `stats/<key>/...` columns), meta/info.json
and meta/stats.json. Videos and images are hardlinked where the filesystem allows, everything else copied.
Stats come from lerobot's own compute_episode_stats, folded episode by episode with aggregate_stats exactly
as its recorder folds them, so they are what lerobot itself would have written.

The result is built in a hidden staging folder beside the target and renamed into place only when complete.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.dataset import meta, statsfold
from tactool.dataset.layout import DATA_DIR, EPISODES_DIR, INFO, STATS, decode_split
from tactool.dataset.layout import INDEX_COLUMNS as DEFAULT_KEYS  # lerobot's own: never replaced
from tactool.dataset.publish import building, check_target, copy_tree
from tactool.errors import DatasetError
from tactool.files import write_bytes, write_json

FLOAT_DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class NewColumn:
    key: str  # feature key
    feature: dict[str, Any]  # LeRobot feature spec: {"dtype": "float32", "shape": [n], "names": [...]}
    values: dict[int, npt.NDArray[np.float32]]  # episode_index -> (length, n) array, for every episode


@dataclass
class EditResult:
    out: Path
    backup: Path | None
    rewritten: list[str] = field(default_factory=list)  # relative posix paths written anew (sidecars too)
    linked: int = 0
    copied: int = 0


@dataclass(frozen=True)
class _Col:
    key: str
    feature: dict[str, Any]
    n: int
    dtype: str
    raw: dict[int, Any]  # the caller's values, checked against the episodes by _with_values
    flat: npt.NDArray[Any] | None = None  # every row, episodes in ascending index order, frames in order
    by_episode: dict[int, npt.NDArray[Any]] = field(default_factory=dict)  # (length,) for n == 1, else (length, n)

    def rows(self, pos: npt.NDArray[np.int64]) -> npt.NDArray[Any]:
        assert self.flat is not None, "values not checked yet"
        return self.flat[pos]


def write_columns(src: Path, out: Path | None, columns: list[NewColumn], *, in_place: bool = False,
                  overwrite: bool = False, sidecars: dict[str, bytes] | None = None,
                  tool: str = "gate") -> EditResult:
    """Write `src` with `columns` replaced or added to `out` (or to `src` itself, keeping a backup); `tool`
    names the staging folder (tactool.dataset.layout.staging_dir)."""
    src = Path(src)
    target = check_target(src, out, in_place=in_place, overwrite=overwrite)
    info = meta.info(src, v3=True)
    cols = _prepare_columns(src, info, columns)
    lengths = meta.episode_lengths(src)
    data_files = sorted((src / DATA_DIR).rglob("*.parquet"))
    if not data_files:
        raise DatasetError(f"{src / DATA_DIR}: no parquet files")
    positions = _row_positions(src, data_files, lengths)
    cols = [_with_values(c, src, lengths) for c in cols]
    side = _check_sidecars(src, sidecars or {})

    res = EditResult(out=target, backup=None)
    with building(target, tool, "the edited dataset", in_place=in_place) as build:
        staging = build.staging
        rewrite = {f.relative_to(src).as_posix() for f in data_files}
        ep_files = sorted((src / EPISODES_DIR).rglob("*.parquet"))
        rewrite |= {f.relative_to(src).as_posix() for f in ep_files}
        rewrite |= {INFO} | ({STATS} if (src / STATS).is_file() else set())
        res.linked, res.copied = copy_tree(src, staging, rewrite)
        new_features = _merged_features(info["features"], cols)
        for f in data_files:
            _rewrite_data(f, staging / f.relative_to(src), cols, positions[f], new_features)
        episode_stats = _episode_stats(cols)
        for f in ep_files:
            _rewrite_episodes(f, staging / f.relative_to(src), cols, episode_stats)
        write_json(staging / INFO, {**info, "features": new_features}, "lerobot")
        if (src / STATS).is_file():
            write_json(staging / STATS, _merged_stats(src / STATS, cols, episode_stats), "lerobot")
        for rel, blob in side.items():
            dst = staging / rel
            if dst.is_symlink() or dst.exists():
                dst.unlink()  # a hardlinked copy: writing through it would change the source
            write_bytes(dst, blob)
        res.rewritten = sorted(rewrite | set(side))
    res.backup = build.backup
    return res










def _prepare_columns(src: Path, info: dict[str, Any], columns: list[NewColumn]) -> list[_Col]:
    where = src / INFO
    if not columns:
        raise DatasetError(f"{src}: no columns to write")
    seen: set[str] = set()
    cols = []
    for c in columns:
        if c.key in seen:
            raise DatasetError(f"{src}: column {c.key!r} given twice")
        seen.add(c.key)
        if c.key in DEFAULT_KEYS or c.key.startswith(("stats/", "meta/", "videos/", "data/")):
            raise DatasetError(f"{where}: {c.key!r} is a column lerobot manages; it cannot be replaced")
        old = info["features"].get(c.key)
        if old is not None and old.get("dtype") not in FLOAT_DTYPES:
            raise DatasetError(f"{where}: feature {c.key!r} is {old.get('dtype')}, only float features can be "
                               "replaced")
        dtype, shape, names = c.feature.get("dtype"), c.feature.get("shape"), c.feature.get("names")
        if dtype not in FLOAT_DTYPES:
            raise DatasetError(f"{src}: column {c.key!r}: dtype {dtype!r} is not one of {', '.join(FLOAT_DTYPES)}")
        if (not isinstance(shape, list | tuple) or len(shape) != 1 or not isinstance(shape[0], int)
                or isinstance(shape[0], bool) or shape[0] < 1):
            raise DatasetError(f"{src}: column {c.key!r}: shape {shape!r} is not [n] with n >= 1")
        n = int(shape[0])
        if names is not None and not isinstance(names, dict) and (not isinstance(names, list) or len(names) != n):
            raise DatasetError(f"{src}: column {c.key!r}: names {names!r} do not name {n} values")
        feature = {**c.feature, "shape": [n]}
        cols.append(_Col(c.key, feature, n, str(dtype), dict(c.values)))
    return cols




def _row_positions(src: Path, files: list[Path], lengths: dict[int, int]) -> dict[Path, npt.NDArray[np.int64]]:
    """For each data file, the position of each of its rows in the episode-ordered value arrays.

    Rows are matched by (episode_index, frame_index); every frame of every episode must occur exactly once."""
    import pyarrow.parquet as pq

    eids = np.array(sorted(lengths), dtype=np.int64)
    lens = np.array([lengths[int(e)] for e in eids], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(lens)[:-1])).astype(np.int64)
    total = int(lens.sum())
    out: dict[Path, npt.NDArray[np.int64]] = {}
    for f in files:
        try:
            t = pq.read_table(f, columns=["episode_index", "frame_index"])
        except Exception as err:
            raise DatasetError(f"{f}: cannot read episode_index/frame_index: {err}") from err
        ep = t["episode_index"].to_numpy().astype(np.int64)
        fr = t["frame_index"].to_numpy().astype(np.int64)
        i = np.searchsorted(eids, ep).clip(0, max(len(eids) - 1, 0))
        unknown = ep[eids[i] != ep] if len(eids) else ep
        if len(unknown):
            raise DatasetError(f"{f}: episode {int(unknown[0])} has rows but is not in {EPISODES_DIR}")
        bad = (fr < 0) | (fr >= lens[i])
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise DatasetError(f"{f}: episode {int(ep[k])}: frame_index {int(fr[k])} is outside its "
                               f"{int(lens[i[k]])} frames")
        out[f] = offsets[i] + fr
    seen = np.bincount(np.concatenate(list(out.values())), minlength=total) if out else np.zeros(total, np.int64)
    if (seen != 1).any():
        k = int(np.flatnonzero(seen != 1)[0])
        j = int(np.searchsorted(offsets, k, side="right") - 1)
        raise DatasetError(f"{src / DATA_DIR}: episode {int(eids[j])}: frame {k - int(offsets[j])} occurs "
                           f"{int(seen[k])} times in the data files, expected once")
    return out


def _with_values(c: _Col, src: Path, lengths: dict[int, int]) -> _Col:
    values = c.raw
    missing = sorted(set(lengths) - {int(e) for e in values})
    if missing:
        raise DatasetError(f"{src}: column {c.key!r} has no values for episode {missing[0]}"
                           + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    extra = sorted({int(e) for e in values} - set(lengths))
    if extra:
        raise DatasetError(f"{src}: column {c.key!r} has values for episode {extra[0]}, which the dataset lacks")
    by_episode = {}
    for e in sorted(lengths):
        a = np.asarray(values[e], dtype=c.dtype)
        if a.ndim == 1 and c.n == 1:
            a = a.reshape(-1, 1)
        if a.ndim != 2 or a.shape[1] != c.n:
            raise DatasetError(f"{src}: episode {e}: values for {c.key!r} have shape {a.shape}, "
                               f"expected ({lengths[e]}, {c.n})")
        if a.shape[0] != lengths[e]:
            raise DatasetError(f"{src}: episode {e}: values for {c.key!r} have {a.shape[0]} rows, "
                               f"the episode has {lengths[e]} frames")
        # shape (1,) features live as (N,) in lerobot's episode buffer; its stats are computed on that
        by_episode[e] = a.reshape(-1) if c.n == 1 else a
    flat = np.concatenate([by_episode[e].reshape(-1, c.n) for e in sorted(lengths)])
    return _Col(c.key, c.feature, c.n, c.dtype, c.raw, flat, by_episode)


def _check_sidecars(src: Path, sidecars: dict[str, bytes]) -> dict[str, bytes]:
    out = {}
    for rel, blob in sidecars.items():
        p = PurePosixPath(rel)
        if p.is_absolute() or ".." in p.parts or not p.parts or p.as_posix() in (INFO, STATS) \
                or p.parts[0] == DATA_DIR or p.as_posix().startswith(EPISODES_DIR + "/"):
            raise DatasetError(f"{src}: sidecar path {rel!r} must be relative, inside the dataset and not one "
                               "of the files this edit rewrites")
        out[p.as_posix()] = bytes(blob)
    return out




def _merged_features(features: dict[str, Any], cols: list[_Col]) -> dict[str, Any]:
    """Replace existing features in place; new ones go before lerobot's own columns, as create() orders them."""
    given = {c.key: c.feature for c in cols}
    keys = list(features)
    at = next((i for i, k in enumerate(keys) if k in DEFAULT_KEYS), len(keys))
    new = {k: f for k, f in given.items() if k not in features}
    return {**{k: given.get(k, features[k]) for k in keys[:at]}, **new,
            **{k: given.get(k, features[k]) for k in keys[at:]}}


def _hf_feature(c: _Col) -> Any:
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    return get_hf_features_from_features({c.key: {**c.feature, "shape": (c.n,)}})


def _arrow_column(c: _Col, pos: npt.NDArray[np.int64]) -> tuple[Any, Any]:
    """(field, array) of the Arrow type lerobot writes: a scalar for shape (1,), a fixed-size list for (n,)."""
    import pyarrow as pa

    ty = _hf_feature(c).arrow_schema.field(c.key).type
    vals = c.rows(pos)
    if c.n == 1:
        arr = pa.array(vals.reshape(-1), type=ty)
    else:
        arr = pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1)), type=ty)
    return pa.field(c.key, ty), arr


def _hf_metadata(old: bytes | None, table: Any, cols: list[_Col], features: dict[str, Any],
                 seed: str) -> bytes:
    """The `huggingface` schema metadata (datasets' Features of the file's columns), with the new columns."""
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    try:
        meta = json.loads(old) if old else {}
        old_feats = meta.get("info", {}).get("features", {})
    except ValueError:
        meta, old_feats = {}, {}
    numeric = {k: {**v, "shape": tuple(v["shape"])} for k, v in features.items()
               if k in table.column_names and v.get("dtype") != "video"}
    hf = get_hf_features_from_features(numeric).to_dict()
    new = {c.key for c in cols}
    feats = {}
    for name in table.column_names:
        if name in new or name not in old_feats:
            if name in hf:
                feats[name] = hf[name]
        else:
            feats[name] = old_feats[name]
    meta = {**meta, "info": {**meta.get("info", {}), "features": feats}}
    if "fingerprint" in meta:
        # datasets gives every new table its own fingerprint; derive it from the content for reproducibility
        meta["fingerprint"] = hashlib.sha256(seed.encode()).hexdigest()[:16]
    return json.dumps(meta).encode()


def write_like(pf: Any, table: Any, dst: Path) -> None:
    """Write `table` with the source file's row groups (lerobot writes one per episode) and codec."""
    import pyarrow.parquet as pq

    md = pf.metadata
    codec = md.row_group(0).column(0).compression.lower() if md.num_row_groups and md.num_columns else "snappy"
    codec = {"uncompressed": "none", "lz4_raw": "lz4"}.get(codec, codec)
    codec = codec if codec in ("none", "snappy", "gzip", "brotli", "lz4", "zstd") else "snappy"
    sizes = [md.row_group(i).num_rows for i in range(md.num_row_groups)] or [table.num_rows]
    with pq.ParquetWriter(dst, table.schema, compression=codec, use_dictionary=True) as w:
        start = 0
        for n in sizes:
            w.write_table(table.slice(start, n), row_group_size=max(n, 1))
            start += n


def _rewrite_data(src: Path, dst: Path, cols: list[_Col], pos: npt.NDArray[np.int64],
                  features: dict[str, Any]) -> None:
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(src)
        table = pf.read()
    except Exception as err:
        raise DatasetError(f"{src}: cannot read it: {err}") from err
    for c in cols:
        fld, arr = _arrow_column(c, pos)
        names = table.column_names
        if c.key in names:
            table = table.set_column(names.index(c.key), fld, arr)
        else:
            at = names.index("timestamp") if "timestamp" in names else len(names)
            table = table.add_column(at, fld, arr)
    md = dict(table.schema.metadata or {})
    seed = hashlib.sha256(md.get(b"huggingface", b"")).hexdigest() + "".join(
        c.key + hashlib.sha256(c.rows(pos).tobytes()).hexdigest() for c in cols)
    md[b"huggingface"] = _hf_metadata(md.get(b"huggingface"), table, cols, features, seed)
    write_like(pf, table.replace_schema_metadata(md), dst)


def _episode_stats(cols: list[_Col]) -> dict[str, dict[int, dict[str, npt.NDArray[Any]]]]:
    """key -> episode -> lerobot's per-episode stats of that column."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    out: dict[str, dict[int, dict[str, npt.NDArray[Any]]]] = {}
    for c in cols:
        feats = {c.key: {**c.feature, "shape": (c.n,)}}
        out[c.key] = {e: compute_episode_stats({c.key: a}, feats)[c.key] for e, a in c.by_episode.items()}
    return out


def _rewrite_episodes(src: Path, dst: Path, cols: list[_Col],
                      stats: dict[str, dict[int, dict[str, npt.NDArray[Any]]]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(src)
        table = pf.read()
    except Exception as err:
        raise DatasetError(f"{src}: cannot read it: {err}") from err
    episodes = [int(e) for e in table["episode_index"].to_pylist()]
    for c in cols:
        prefix = f"stats/{c.key}/"
        names = table.column_names
        old = [i for i, n in enumerate(names) if n.startswith(prefix)]
        if old:
            at = old[0]
            table = table.drop_columns([names[i] for i in old])
        else:
            at = _stats_position(names)
        first = stats[c.key][episodes[0]] if episodes else {}
        for j, stat in enumerate(first):
            # lerobot builds this table with pa.Table.from_pydict on lists: doubles, and int64 for count
            ty = pa.list_(pa.int64() if stat == "count" else pa.float64())
            arr = pa.array([stats[c.key][e][stat].tolist() for e in episodes], type=ty)
            table = table.add_column(at + j, prefix + stat, arr)
    write_like(pf, table, dst)


def _stats_position(names: list[str]) -> int:
    """Where a new feature's stats columns go: before lerobot's own columns' stats, as save_episode orders them."""
    for i, n in enumerate(names):
        if n.startswith("stats/") and n.split("/")[1] in DEFAULT_KEYS:
            return i
    last = [i for i, n in enumerate(names) if n.startswith("stats/")]
    if last:
        return last[-1] + 1
    return names.index("meta/episodes/chunk_index") if "meta/episodes/chunk_index" in names else len(names)


def _merged_stats(path: Path, cols: list[_Col], stats: dict[str, dict[int, dict[str, npt.NDArray[Any]]]]) -> Any:
    from lerobot.datasets.utils import serialize_dict

    old = meta.read_json(path)
    if not isinstance(old, dict):
        raise DatasetError(f"{path}: not a JSON object")
    out = dict(old)
    for c in cols:
        # episode by episode, on the float64 values convert's per-episode stats.json files hold
        agg = statsfold.fold({c.key: {k: v.astype(np.float64) if v.dtype.kind == "f" else v
                                      for k, v in stats[c.key][e].items()}} for e in sorted(stats[c.key]))
        if agg is not None:
            out[c.key] = serialize_dict(agg)[c.key]
    return out



def set_splits(root: Path, splits: dict[str, str]) -> None:
    """Replace info.json's splits ({"train": "0:24", "val": "24:32,40:42"}, tactool.dataset.layout's codec)
    in place, atomically."""
    info = meta.info(root, v3=True)
    n = int(info.get("total_episodes", 0))
    for name, span in splits.items():
        try:
            episodes = decode_split(span)
        except ValueError as err:
            raise DatasetError(f"{root / INFO}: split {name!r} = {span!r}: {err}") from err
        if bad := [e for e in episodes if not 0 <= e < n]:
            raise DatasetError(f"{root / INFO}: split {name!r} = {span!r}: episode {bad[0]} is not in 0..{n - 1}")
    info["splits"] = dict(splits)
    write_json(root / INFO, info, "lerobot")
