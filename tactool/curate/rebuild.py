"""Write a dataset made of some episodes of another, each possibly cut to a frame range, with new tasks,
labels or splits: the one engine behind filter, trim, label and split.

What is rewritten, and how:
- data parquet: the kept rows, row group by row group, in the same files; episode_index, frame_index,
  index, task_index and (for cut episodes) timestamp re-based; other columns, image bytes included, copied;
  a cut episode's new first frame gets rho = delta = 0 and its gate (the contract's rho_0 = 0).
- meta/episodes: the kept rows with new indices, lengths, row ranges, tasks and video spans; per-episode
  stats recomputed where the values changed (lerobot's compute_episode_stats on the episode's rows; image
  stats of cut episodes from their frames), the rest kept.
- meta/stats.json: lerobot's aggregate_stats folded over the kept episodes' stats, episode by episode, as
  lerobot's recorder folds them. meta/info.json, meta/tasks.parquet, tactool's sidecars.
- videos: hardlinked; only the spans move (tactool/curate/videos.py).

Built in a staging folder beside the target and renamed into place (tactool/dataset/edit.py's publish), so a
failure leaves the source untouched and no output.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.curate import sidecars
from tactool.curate.source import Source
from tactool.curate.videos import Placement, Span, image_stats, place, video_stats
from tactool.dataset.layout import INFO, decode_split, encode_split
from tactool.dataset.publish import building, check_target, copy_tree
from tactool.dataset.schema import CONTACT_DELTA, CONTACT_GATE, CONTACT_RHO, TACTOOL_META
from tactool.errors import DatasetError
from tactool.files import write_json

INDEX_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Keep:
    source: int  # episode index in the source dataset
    start: int = 0  # first frame kept
    stop: int | None = None  # one past the last frame kept; None: the episode's end


@dataclass
class Plan:
    keep: list[Keep]
    tasks: dict[int, str] = field(default_factory=dict)  # source episode -> its new task
    records: dict[int, dict[str, Any]] = field(default_factory=dict)  # source episode -> fields of its record
    splits: dict[str, list[int]] | None = None  # split -> new episode indices; None: the source's, renumbered
    compact: bool = False  # re-encode video files that would keep dead spans


@dataclass
class Result:
    out: Path
    backup: Path | None
    episodes: int
    frames: int
    episode_map: list[int]  # new index -> source index
    videos: Placement
    splits: dict[str, str]
    notes: list[str] = field(default_factory=list)


def build(src: Source, out: Path | None, plan: Plan, step: dict[str, Any], *, in_place: bool = False,
          overwrite: bool = False, progress: Progress | None = None) -> Result:
    """Write `plan` applied to `src` to `out` (or in place of `src`, keeping a backup); `step` is the
    provenance entry recorded in the result's manifest."""
    say = progress or (lambda _msg: None)
    target = check_target(src.root, out, in_place=in_place, overwrite=overwrite)
    spans = _spans(src, plan)
    with building(target, "curate", "the curated dataset", in_place=in_place) as pub:
        staging = pub.staging
        copy_tree(src.root, staging, _rewritten(src.root))
        tasks, task_of = _tasks(src, spans, plan)
        say("data")
        scan = _write_data(src, staging, spans, task_of)
        say("videos")
        vids = place(src, staging, spans, compact=plan.compact)
        say("stats")
        _recompute_stats(src, spans, scan)
        ep_stats = _write_episodes(src, staging, spans, tasks, task_of, scan, vids)
        _write_stats(src, staging, ep_stats)
        splits = _splits(src, spans, plan)
        _write_info(src, staging, spans, tasks, splits)
        _write_tasks(staging, tasks)
        say("sidecars")
        notes = sidecars.write(src, staging, spans, {s.new: tasks[task_of[s.new]] for s in spans}, plan.records,
                               scan.rho, step)
    return Result(target, pub.backup, len(spans), sum(s.n for s in spans), [s.source for s in spans], vids, splits,
                  notes)


def _spans(src: Source, plan: Plan) -> list[Span]:
    if not plan.keep:
        raise DatasetError(f"{src.root}: no episode would be left; nothing written")
    out: list[Span] = []
    last = -1
    for k in plan.keep:
        if not 0 <= k.source < src.n:
            raise DatasetError(f"{src.root}: episode {k.source} does not exist (episodes 0..{src.n - 1})")
        if k.source <= last:
            raise DatasetError(f"{src.root}: episodes must be kept in their order, once each ({k.source} after "
                               f"{last})")
        last = k.source
        n = src.length(k.source)
        stop = n if k.stop is None else k.stop
        if not 0 <= k.start < stop <= n:
            raise DatasetError(f"{src.root}: episode {k.source}: frames {k.start}:{stop} are not a non-empty "
                               f"range of its {n} frames")
        out.append(Span(k.source, k.start, stop, len(out)))
    return out


def _rewritten(root: Path) -> set[str]:
    """Files the copy skips: written anew, or (videos) placed one by one."""
    skip = {INFO, "meta/stats.json", "meta/tasks.parquet", f"{TACTOOL_META}/manifest.json",
            f"{TACTOOL_META}/phases.parquet"}
    for d in ("data", "meta/episodes", "videos", f"{TACTOOL_META}/episodes"):
        if (root / d).is_dir():
            skip |= {p.relative_to(root).as_posix() for p in (root / d).rglob("*") if p.is_file()}
    return skip


def _tasks(src: Source, spans: list[Span], plan: Plan) -> tuple[list[str], dict[int, int]]:
    """The task table (the source's tasks still used, in their order, then new ones) and each new episode's
    task index."""
    from tactool.dataset.reader import tasks as read_tasks

    text = {s.new: plan.tasks.get(s.source, src.task(s.source)) for s in spans}
    for e, t in text.items():
        if not t.strip():
            raise DatasetError(f"{src.root}: episode {spans[e].source} would have an empty task")
    used = set(text.values())
    order = [t for t in read_tasks(src.root) if t in used]
    order += [t for t in dict.fromkeys(text[s.new] for s in spans) if t not in order]
    at = {t: i for i, t in enumerate(order)}
    return order, {n: at[t] for n, t in text.items()}


@dataclass
class _Scan:
    rows: dict[int, tuple[int, int]] = field(default_factory=dict)  # new episode -> [from, to) global index
    columns: dict[int, dict[str, list[npt.NDArray[Any]]]] = field(default_factory=dict)  # stats input
    images: dict[int, dict[str, dict[int, npt.NDArray[np.uint8]]]] = field(default_factory=dict)
    stats: dict[int, dict[str, dict[str, Any]]] = field(default_factory=dict)  # recomputed episode stats
    rho: dict[int, npt.NDArray[np.float64]] = field(default_factory=dict)  # cut episodes' rho


def _numeric_keys(src: Source) -> list[str]:
    return [k for k, f in src.info["features"].items() if f.get("dtype") not in ("video", "image", "string")]


def _write_data(src: Source, dst: Path, spans: list[Span], task_of: dict[int, int]) -> _Scan:
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import auto_downsample_height_width, sample_indices

    from tactool.core.gate import gate
    from tactool.dataset.reader import data_files

    n_src = src.n
    new_of = np.full(n_src, -1, np.int64)
    start = np.zeros(n_src, np.int64)
    stop = np.zeros(n_src, np.int64)
    for s in spans:
        new_of[s.source], start[s.source], stop[s.source] = s.new, s.start, s.stop
    task_idx = np.array([task_of[s.new] for s in spans], np.int64)
    cut = {s.new for s in spans if s.start > 0 or s.stop < src.length(s.source)}
    numeric = _numeric_keys(src)
    image_keys = src.image_keys()
    samples = {s.new: set(sample_indices(s.n)) for s in spans if s.new in cut}
    g0 = float(gate(np.zeros(1), src.gate_params())[0]) \
        if CONTACT_GATE in src.info["features"] else 0.0
    fps = src.fps
    scan = _Scan()
    counter = 0
    for f in data_files(src.root):
        try:
            pf = pq.ParquetFile(f)
        except Exception as err:
            raise DatasetError(f"{f}: cannot read it: {err}") from err
        writer = None
        try:
            for rg in range(pf.num_row_groups):
                t = pf.read_row_group(rg)
                ep = t["episode_index"].to_numpy().astype(np.int64)
                fr = t["frame_index"].to_numpy().astype(np.int64)
                if len(ep) and (ep.min() < 0 or ep.max() >= n_src):
                    bad = int(ep[(ep < 0) | (ep >= n_src)][0])
                    raise DatasetError(f"{f}: rows of episode {bad}, which meta/episodes does not list")
                keep = (new_of[ep] >= 0) & (fr >= start[ep]) & (fr < stop[ep])
                if not keep.any():
                    continue
                t = t.filter(pa.array(keep))
                ep, fr = ep[keep], fr[keep]
                new_ep = new_of[ep]
                new_fr = fr - start[ep]
                index = np.arange(counter, counter + len(ep), dtype=np.int64)
                counter += len(ep)
                for e in np.unique(new_ep):
                    m = new_ep == e
                    lo = scan.rows.get(int(e), (int(index[m][0]), 0))[0]
                    if not np.array_equal(index[m] - lo, new_fr[m]):
                        raise DatasetError(f"{f}: rows of episode {spans[int(e)].source} are not in frame order "
                                           "or not contiguous")
                    scan.rows[int(e)] = (lo, int(index[m][-1]) + 1)
                shifted = start[ep] > 0
                cols: dict[str, npt.NDArray[Any]] = {"episode_index": new_ep, "frame_index": new_fr,
                                                     "index": index, "task_index": task_idx[new_ep]}
                if shifted.any():
                    ts = t["timestamp"].to_numpy().astype(np.float32)
                    ts[shifted] = (new_fr[shifted] / fps).astype(np.float32)
                    cols["timestamp"] = ts
                    first = shifted & (new_fr == 0)
                    if first.any():
                        for key, value in ((CONTACT_DELTA, 0.0), (CONTACT_RHO, 0.0), (CONTACT_GATE, g0)):
                            if key in t.column_names:
                                a = _as_numpy(t[key])
                                a[first] = value
                                cols[key] = a
                for key, a in cols.items():
                    i = t.column_names.index(key)
                    t = t.set_column(i, t.schema.field(i), _to_arrow(a, t.schema.field(i).type))
                _collect(scan, t, new_ep, new_fr, cut, numeric, image_keys, samples, fps,
                         auto_downsample_height_width)
                if writer is None:
                    dst_f = dst / f.relative_to(src.root)
                    dst_f.parent.mkdir(parents=True, exist_ok=True)
                    writer = pq.ParquetWriter(dst_f, t.schema, compression=_codec(pf), use_dictionary=True)
                writer.write_table(t, row_group_size=max(t.num_rows, 1))
        finally:
            if writer is not None:
                writer.close()
    for s in spans:
        lo, hi = scan.rows.get(s.new, (0, 0))
        if hi - lo != s.n:
            raise DatasetError(f"{src.root / 'data'}: episode {s.source} has {hi - lo} of its {s.n} kept rows")
    return scan


def _collect(scan: _Scan, t: Any, new_ep: npt.NDArray[np.int64], new_fr: npt.NDArray[np.int64], cut: set[int],
             numeric: list[str], image_keys: list[str], samples: dict[int, set[int]], fps: float,
             downsample: Callable[[Any], Any]) -> None:
    """Keep what the stats of changed episodes are computed from: every episode's index columns, a cut
    episode's numeric columns and its sampled stored images."""
    import cv2

    for e in np.unique(new_ep):
        m = new_ep == e
        e = int(e)
        cols = scan.columns.setdefault(e, {})
        keys = numeric if e in cut else [k for k in INDEX_KEYS if k in numeric]
        for k in keys:
            if k == "timestamp":
                # lerobot's episode buffer holds frame_index / fps in float64; its stats are computed on that
                a: npt.NDArray[Any] = new_fr[m] / fps
            else:
                a = _as_numpy(t[k].filter(_mask(m)))
            cols.setdefault(k, []).append(a)
        if e in cut and CONTACT_RHO in t.column_names:
            scan.rho[e] = np.concatenate([scan.rho.get(e, np.zeros(0)), _as_numpy(t[CONTACT_RHO].filter(_mask(m)))
                                          .reshape(-1).astype(np.float64)])
        if e not in cut:
            continue
        for k in image_keys:
            frames = np.flatnonzero(m)
            want = [int(i) for i in frames if int(new_fr[i]) in samples[e]]
            for i in want:
                cell = t[k][i].as_py()
                data = cell.get("bytes") if isinstance(cell, dict) else None
                img = None if data is None else cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                if img is None:
                    raise DatasetError(f"{k}: episode frame {int(new_fr[i])} holds no decodable image")
                scan.images.setdefault(e, {}).setdefault(k, {})[int(new_fr[i])] = \
                    downsample(np.ascontiguousarray(img[..., ::-1].transpose(2, 0, 1)))


def _mask(m: npt.NDArray[np.bool_]) -> Any:
    import pyarrow as pa

    return pa.array(m)


def _as_numpy(col: Any) -> npt.NDArray[Any]:
    """A scalar column as (N,), a fixed-size list column as (N, n), in the column's own dtype."""
    import pyarrow as pa

    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    if pa.types.is_fixed_size_list(arr.type):
        flat = arr.flatten().to_numpy(zero_copy_only=False)
        return np.array(flat).reshape(len(arr), arr.type.list_size)
    if pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        return np.array(arr.to_pylist())
    return np.array(arr.to_numpy(zero_copy_only=False))


def _to_arrow(a: npt.NDArray[Any], ty: Any) -> Any:
    import pyarrow as pa

    if pa.types.is_fixed_size_list(ty):
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), type=ty.value_type), type=ty)
    return pa.array(a.reshape(-1), type=ty)


def _codec(pf: Any) -> str:
    md = pf.metadata
    codec = md.row_group(0).column(0).compression.lower() if md.num_row_groups and md.num_columns else "snappy"
    codec = {"uncompressed": "none", "lz4_raw": "lz4"}.get(codec, codec)
    return codec if codec in ("none", "snappy", "gzip", "brotli", "lz4", "zstd") else "snappy"


def _recompute_stats(src: Source, spans: list[Span], scan: _Scan) -> None:
    """Recomputed per-episode stats: numeric and image features of cut episodes, index columns of all."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    feats = {k: {**f, "shape": tuple(f["shape"])} for k, f in src.info["features"].items()}
    for s in spans:
        cols = scan.columns.get(s.new, {})
        data = {k: np.concatenate(v) for k, v in cols.items()}
        st: dict[str, dict[str, Any]] = compute_episode_stats(data, {k: feats[k] for k in data}) if data else {}
        if s.start > 0 or s.stop < src.length(s.source):
            for key in src.video_keys():
                st[key] = video_stats(src, key, s)
            for key, frames in scan.images.get(s.new, {}).items():
                st[key] = image_stats([frames[i] for i in sorted(frames)])
        scan.stats[s.new] = st


def _write_episodes(src: Source, dst: Path, spans: list[Span], tasks: list[str], task_of: dict[int, int],
                    scan: _Scan, vids: Placement) -> dict[int, dict[str, dict[str, Any]]]:
    """meta/episodes with the kept rows; returns every kept episode's stats (for meta/stats.json)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    by_source = {s.source: s for s in spans}
    old_task = _old_task_index(src)
    out: dict[int, dict[str, dict[str, Any]]] = {}
    files = sorted((src.root / "meta" / "episodes").rglob("*.parquet"))
    for f in files:
        table = pq.read_table(f)
        rows = [i for i, e in enumerate(table["episode_index"].to_pylist()) if int(e) in by_source]
        if not rows:
            continue
        table = table.take(pa.array(rows, pa.int64()))
        kept = [by_source[int(e)] for e in table["episode_index"].to_pylist()]
        recompute = {s.new: _stats_to_replace(src, s, scan, task_of, old_task) for s in kept}
        new_cols: dict[str, list[Any]] = {
            "episode_index": [s.new for s in kept],
            "tasks": [[tasks[task_of[s.new]]] for s in kept],
            "length": [s.n for s in kept],
            "dataset_from_index": [scan.rows[s.new][0] for s in kept],
            "dataset_to_index": [scan.rows[s.new][1] for s in kept],
        }
        for key in src.video_keys():
            for j, part in enumerate(("chunk_index", "file_index", "from_timestamp", "to_timestamp")):
                new_cols[f"videos/{key}/{part}"] = [vids.spans[s.new][key][j] for s in kept]
        for name in table.column_names:
            if not name.startswith("stats/") or name.count("/") != 2:
                continue
            _, key, stat = name.split("/")
            old = table[name].to_pylist()
            vals = []
            for s, o in zip(kept, old, strict=True):
                st = recompute[s.new].get(key)
                vals.append(np.asarray(st[stat]).tolist() if st is not None and stat in st else o)
            new_cols[name] = vals
        for name, vals in new_cols.items():
            if name in table.column_names:
                i = table.column_names.index(name)
                table = table.set_column(i, table.schema.field(i), pa.array(vals, type=table.schema.field(i).type))
        md = {k: v for k, v in (table.schema.metadata or {}).items() if k != b"pandas"}  # its row count is stale
        table = table.replace_schema_metadata(md)
        d = dst / f.relative_to(src.root)
        d.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, d)
        for s, i in zip(kept, range(table.num_rows), strict=True):
            out[s.new] = _row_stats(table, i)
    return out


def _old_task_index(src: Source) -> dict[int, int]:
    from tactool.dataset.reader import tasks as read_tasks

    at = {t: i for i, t in enumerate(read_tasks(src.root))}
    return {e: at.get(src.task(e), -1) for e in range(src.n)}


def _stats_to_replace(src: Source, s: Span, scan: _Scan, task_of: dict[int, int],
                      old_task: dict[int, int]) -> dict[str, dict[str, Any]]:
    """The recomputed stats that replace stored ones: all of a cut episode's, and an uncut episode's index
    columns only where they changed (new episode index, rows moved, new task index)."""
    st = scan.stats.get(s.new, {})
    if s.start > 0 or s.stop < src.length(s.source):
        return st
    row = src.episodes[s.source]
    out: dict[str, dict[str, Any]] = {}
    if s.new != s.source or scan.rows[s.new][0] != int(row["dataset_from_index"]):
        out.update({k: st[k] for k in ("episode_index", "index") if k in st})
    if task_of[s.new] != old_task[s.source] and "task_index" in st:
        out["task_index"] = st["task_index"]
    return out


def _row_stats(table: Any, i: int) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name in table.column_names:
        if name.startswith("stats/") and name.count("/") == 2:
            _, key, stat = name.split("/")
            v = table[name][i].as_py()
            out.setdefault(key, {})[stat] = np.asarray(v, dtype=np.int64 if stat == "count" else np.float64)
    return out


def _write_stats(src: Source, dst: Path, ep_stats: dict[int, dict[str, dict[str, Any]]]) -> None:
    from lerobot.datasets.io_utils import load_stats

    write_folded_stats(dst, ep_stats, load_stats(src.root) or {})


def write_folded_stats(dst: Path, ep_stats: dict[int, dict[str, dict[str, Any]]], old: dict[str, Any]) -> None:
    """meta/stats.json as lerobot's recorder folds it, aggregate_stats([running, episode]) episode by episode,
    over every episode's stats; a key no episode has stats for keeps its `old` entry."""
    from lerobot.datasets.io_utils import write_stats

    from tactool.dataset import statsfold

    agg = statsfold.fold(ep_stats[e] for e in sorted(ep_stats)) or {}
    write_stats({**{k: agg.get(k, v) for k, v in old.items()}, **agg}, dst)


def episode_stats(root: Path) -> dict[int, dict[str, dict[str, Any]]]:
    """Every episode's stats as meta/episodes stores them."""
    import pyarrow.parquet as pq

    out: dict[int, dict[str, dict[str, Any]]] = {}
    for f in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        table = pq.read_table(f)
        for i, e in enumerate(table["episode_index"].to_pylist()):
            out[int(e)] = _row_stats(table, i)
    return out


def _splits(src: Source, spans: list[Span], plan: Plan) -> dict[str, str]:
    n = len(spans)
    if plan.splits is not None:
        return {k: encode_split(v) for k, v in plan.splits.items() if v}
    new_of = {s.source: s.new for s in spans}
    out = {}
    for name, text in (src.info.get("splits") or {}).items():
        try:
            old = decode_split(str(text))
        except ValueError as err:
            raise DatasetError(f"{src.root / INFO}: split {name!r} = {text!r}: {err}") from err
        new = [new_of[e] for e in old if e in new_of]
        if new:
            out[name] = encode_split(new)
    return out or {"train": f"0:{n}"}


def _write_info(src: Source, dst: Path, spans: list[Span], tasks: list[str], splits: dict[str, str]) -> None:
    info = dict(src.info)
    info.update(total_episodes=len(spans), total_frames=sum(s.n for s in spans), total_tasks=len(tasks),
                splits=splits)
    write_json(dst / INFO, info, "lerobot")


def _write_tasks(dst: Path, tasks: list[str]) -> None:
    import pandas as pd
    from lerobot.datasets.io_utils import write_tasks

    write_tasks(pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")), dst)


def relabel(src: Source, out: Path | None, step: dict[str, Any], *, records: dict[int, dict[str, Any]] | None = None,
            splits: dict[str, list[int]] | None = None, in_place: bool = False, overwrite: bool = False) -> Result:
    """A copy of `src` in which only sidecar fields of episode records and/or info.json's splits change: data,
    episode metadata and stats are copied as they are, videos and images hardlinked."""
    import copy

    from tactool.curate.provenance import appended
    from tactool.dataset.schema import EPISODE_META, MANIFEST

    target = check_target(src.root, out, in_place=in_place, overwrite=overwrite)
    records = records or {}
    for e in records:
        src.meta_of(e, "setting its labels")
    skip = {INFO, MANIFEST} | {EPISODE_META.format(index=e) for e in records}
    enc = {k: encode_split(v) for k, v in splits.items() if v} if splits is not None else \
        dict(src.info.get("splits") or {})
    with building(target, "curate", "the curated dataset", in_place=in_place) as pub:
        staging = pub.staging
        copy_tree(src.root, staging, skip)
        write_json(staging / INFO, {**src.info, "splits": enc}, "lerobot")
        for e, fields in records.items():
            write_json(staging / EPISODE_META.format(index=e), {**copy.deepcopy(src.meta[e]), **fields})
        write_json(staging / MANIFEST, appended(src.manifest, step))
    backup = pub.backup
    videos = sorted((target / "videos").rglob("*.mp4")) if (target / "videos").is_dir() else []
    backed = backup if backup is not None else src.root
    linked = sum(1 for v in videos if (backed / v.relative_to(target)).is_file()
                 and os.path.samefile(v, backed / v.relative_to(target)))
    vids = Placement(files=len(videos), linked=linked, copied=len(videos) - linked)
    return Result(target, backup, src.n, sum(src.length(e) for e in range(src.n)), list(range(src.n)), vids, enc)
