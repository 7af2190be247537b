"""The checks that apply to any LeRobot v3.0 dataset: lerobot loads it, the declared features match the
columns, rows and timestamps, video frame counts, stored images, NaN/inf, stats against the data."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tactool.core.roles import FPS
from tactool.errors import DatasetError, one_line
from tactool.validate.context import ARROW, F64, FLOATS, INFO, Ctx

STAT_KEYS = ("min", "max", "mean", "count")
TS_TOL = 1e-4  # s: a timestamp on the grid is frame_index / fps within this


def _dim(names: Any, c: int) -> str:
    return str(names[c]) if isinstance(names, list) and c < len(names) else str(c)


def _check_load(ctx: Ctx) -> None:
    """lerobot's LeRobotDataset opens it (without reaching for the Hub); codebase_version and fps."""
    from tactool.dataset.lerobot_compat import open_dataset

    if ctx.info.get("codebase_version") != "v3.0":
        ctx.add("error", f"codebase_version is {ctx.info.get('codebase_version')!r}, not 'v3.0'", file=INFO)
    if not (ctx.fps > 0 and ctx.fps.is_integer()):
        ctx.add("error", f"fps is {ctx.info.get('fps')!r}, not a positive integer", file=INFO)
    # lerobot downloads what it misses on disk (meta/, data, videos): say so instead of reaching for the network
    lacks = [f"meta/{p}" for p in ("tasks.parquet", "episodes") if not (ctx.root / "meta" / p).exists()]
    lacks += [] if ctx.files else ["data/*.parquet"]
    if missing := [e for e in ctx.selected if e not in ctx.rows]:
        lacks.append(f"rows of episode(s) {', '.join(map(str, missing[:10]))}")
    videos = {_video_file(ctx, k, e) for k in ctx.keys("video") for e in ctx.selected}
    if gone := sorted(ctx.rel(p) for p in videos if p is not None and not p.is_file()):
        lacks.append(f"{len(gone)} video file(s), e.g. {gone[0]} (see videos)")
    if lacks:
        ctx.add("error", f"lerobot cannot load it locally (it would try the Hub): no {'; no '.join(lacks)}")
        return
    try:
        ds = open_dataset(ctx.root, None if ctx.full else ctx.selected)
    except Exception as err:
        ctx.add("error", f"lerobot cannot load it: {type(err).__name__}: {one_line(str(err))}")
        return
    rows = sum(len(ctx.rows[e]) for e in ctx.selected)
    if len(ds.hf_dataset) != rows:
        ctx.add("error", f"lerobot loads {len(ds.hf_dataset)} rows, the data files hold {rows}")


def _video_file(ctx: Ctx, key: str, e: int) -> Path | None:
    from tactool.dataset.frames import video_span

    try:
        return video_span(ctx.root, key, ctx.meta_rows[e])[0]
    except (DatasetError, KeyError, TypeError, ValueError):
        return None


def _check_features(ctx: Ctx) -> None:
    """Every feature of info.json has its column (or its videos) of the declared type and width."""
    for key, f in ctx.features.items():
        dtype, shape = f.get("dtype"), list(f.get("shape") or [])
        if dtype == "video":
            if not any(c.startswith(f"videos/{key}/") for m in ctx.meta_rows.values() for c in m):
                ctx.add("error", "video feature without videos/<key>/* columns", file="meta/episodes", key=key)
            continue
        if dtype == "language":  # lerobot's language annotations (tactool curate annotate): lists of rows
            for path, schema in zip(ctx.files, ctx.schemas, strict=True):
                if schema is not None and key not in schema.names:
                    ctx.add("error", "column missing", file=ctx.rel(path), key=key)
            continue
        if dtype not in (*ARROW, "image", "string"):
            ctx.add("warning", f"dtype {dtype!r} is not checked", file=INFO, key=key)
            continue
        want = ("image", None) if dtype == "image" else (ARROW.get(str(dtype), "string"), int(np.prod(shape or [1])))
        for path, schema in zip(ctx.files, ctx.schemas, strict=True):
            if schema is not None and key not in schema.names:
                ctx.add("error", "column missing", file=ctx.rel(path), key=key)
            elif schema is not None and _arrow_kind(schema.field(key).type) not in (want, (want[0], -1)):
                ctx.add("error", f"column is {schema.field(key).type}, {INFO} declares {dtype} {shape}",
                        file=ctx.rel(path), key=key)
    for path, schema in zip(ctx.files, ctx.schemas, strict=True):
        for name in [] if schema is None else sorted(set(schema.names) - set(ctx.features)):
            ctx.add("warning", f"column not declared in {INFO}", file=ctx.rel(path), key=name)


def _arrow_kind(t: Any) -> tuple[str, int | None]:
    """(element type, width) of a parquet column type: width -1 for variable lists; ('image', None) for images."""
    import pyarrow as pa

    if pa.types.is_struct(t) and {t.field(i).name for i in range(t.num_fields)} >= {"bytes", "path"}:
        return "image", None
    if pa.types.is_fixed_size_list(t):
        return str(t.value_type), int(t.list_size)
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        return str(t.value_type), -1
    return str(t), 1


def _check_rows(ctx: Ctx) -> None:
    """frame_index and index contiguous, lengths as meta/episodes says, timestamps on the grid; the totals."""
    if "frame_index" not in ctx.cols or "timestamp" not in ctx.cols:
        ctx.add("error", "the data files lack a readable frame_index or timestamp column", file="data")
        return
    for e in ctx.selected:
        m, file, pos = ctx.meta_rows[e], ctx.data_file(e), ctx.rows.get(e)
        if pos is None:
            ctx.add("error", f"no rows in the data files (meta/episodes: length {m.get('length')})", file=file,
                    episode=e)
            continue
        n = len(pos)
        if int(m.get("length", -1)) != n:
            ctx.add("error", f"{n} rows, meta/episodes says length {m.get('length')}", file=file, episode=e)
        stored_in = {ctx.rel(ctx.files[i]) for i in np.unique(ctx.file_of[pos])}
        if stored_in != {file}:
            ctx.add("error", f"rows are in {', '.join(sorted(stored_in))}, meta/episodes says {file}", episode=e)
        fi = ctx.cols["frame_index"][pos]
        bad = np.flatnonzero(fi != np.arange(n))
        if bad.size:
            ctx.add("error", f"frame_index {fi[bad[0]]:.0f} where {bad[0]} is due ({bad.size} rows off 0..{n - 1})",
                    file=file, episode=e, frame=int(bad[0]))
        start = int(m.get("dataset_from_index", 0))
        if "index" in ctx.cols and (bad := np.flatnonzero(ctx.cols["index"][pos] != start + np.arange(n))).size:
            ctx.add("error", f"index is not contiguous from dataset_from_index {start} ({bad.size} rows)",
                    file=file, episode=e, frame=int(bad[0]))
        if int(m.get("dataset_to_index", start + n)) - start != n:
            ctx.add("error", f"dataset_to_index - dataset_from_index is {int(m['dataset_to_index']) - start}, the "
                    f"episode has {n} rows", file="meta/episodes", episode=e)
        ts = ctx.cols["timestamp"][pos]
        off = np.abs(ts - np.arange(n) / (ctx.fps or FPS))
        if (bad := np.flatnonzero(~(off <= TS_TOL))).size:
            ctx.add("error", f"timestamp {ts[bad[0]]:.6f} s is off the grid frame_index / fps by {off[bad[0]]:.2e} s"
                    f" ({bad.size} rows beyond {TS_TOL:g} s)", file=file, episode=e, frame=int(bad[0]))
        if (back := np.flatnonzero(~(np.diff(ts) > 0))).size:
            ctx.add("error", f"timestamps do not increase ({back.size} steps)", file=file, episode=e,
                    frame=int(back[0]) + 1)
    if not ctx.full:
        ctx.skip("dataset totals: only some episodes were selected")
        return
    idx = sorted(ctx.meta_rows)
    if idx != list(range(len(idx))):
        ctx.add("error", f"episode indices are not 0..{len(idx) - 1}: {idx[:10]}", file="meta/episodes")
    if orphans := sorted(set(ctx.rows) - set(ctx.meta_rows)):
        ctx.add("error", f"rows of episode(s) {orphans[:10]} that meta/episodes does not list", file="data")
    expect = 0
    for e in idx:
        if (got := int(ctx.meta_rows[e].get("dataset_from_index", expect))) != expect:
            ctx.add("error", f"dataset_from_index is {got}, {expect} is due", file="meta/episodes", episode=e)
        expect = got + int(ctx.meta_rows[e].get("length", 0))
    for what, want in (("total_episodes", len(idx)), ("total_frames", len(ctx.file_of))):
        if ctx.info.get(what) != want:
            ctx.add("error", f"{what} is {ctx.info.get(what)}, the dataset has {want}", file=INFO)


def _check_videos(ctx: Ctx) -> None:
    """Each episode's span [from_timestamp, to_timestamp) of each video holds one frame per row (packets
    counted, not decoded); its first and last frames decode to the feature's shape."""
    import av

    keys = ctx.keys("video")
    times: dict[Path, F64 | None] = {}
    half = 0.5 / (ctx.fps or FPS)
    for done, (key, e) in enumerate(((k, e) for k in keys for e in ctx.selected), 1):
        ctx.tick(done, len(keys) * len(ctx.selected))
        m, shape = ctx.meta_rows[e], list(ctx.features[key].get("shape") or [])
        path = _video_file(ctx, key, e)
        try:
            begin, end = float(m[f"videos/{key}/from_timestamp"]), float(m[f"videos/{key}/to_timestamp"])
        except (KeyError, TypeError, ValueError):
            path = None
        if path is None:
            ctx.add("error", "no video span (chunk/file index, from/to timestamp)", file="meta/episodes", episode=e,
                    key=key)
            continue
        if path not in times:
            times[path] = _packet_times(ctx, path, key, av)
        t = times[path]
        if t is None:
            continue
        n, rows = int(np.count_nonzero((t >= begin - half) & (t < end - half))), len(ctx.rows.get(e, ()))
        if n != rows:
            ctx.add("error", f"{n} frames in [{begin:.3f}, {end:.3f}) s, the episode has {rows} rows",
                    file=ctx.rel(path), episode=e, key=key)
        else:
            _decode_ends(ctx, key, e, shape, ctx.rel(path))


def _packet_times(ctx: Ctx, path: Path, key: str, av: Any) -> F64 | None:
    """Presentation times (s) of a video file's frames, from its packets (video_meta compares the stream's
    size, codec and rate with info.json)."""
    if not path.is_file():
        ctx.add("error", "video file missing", file=ctx.rel(path), key=key)
        return None
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            tb = float(s.time_base or 1)
            return np.asarray([p.pts * tb for p in c.demux(s) if p.pts is not None and p.size], dtype=float)
    except (av.error.FFmpegError, IndexError) as err:
        ctx.add("error", f"not a readable video: {one_line(str(err))}", file=ctx.rel(path), key=key)
        return None


def _decode_ends(ctx: Ctx, key: str, e: int, shape: list[int], file: str) -> None:
    from tactool.dataset.frames import frame_at

    m = ctx.meta_rows[e]
    for k in sorted({0, int(m.get("length", 1)) - 1}):
        try:
            img = frame_at(ctx.root, key, m, k)
        except DatasetError as err:
            ctx.add("error", f"cannot decode: {one_line(str(err))}", file=file, episode=e, frame=k, key=key)
            return
        if shape and list(img.shape) != shape:
            ctx.add("error", f"decodes to {list(img.shape)}, the feature's shape is {shape}", file=file, episode=e,
                    frame=k, key=key)
            return


def _check_images(ctx: Ctx) -> None:
    """Every row of an image feature holds an image (bytes, or a path that exists); each episode's first and
    last image decode to the feature's shape."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    for key in ctx.keys("image"):
        for i, f in enumerate(ctx.files):
            names = [] if ctx.schemas[i] is None else ctx.schemas[i].names
            if not {key, "episode_index", "frame_index"} <= set(names):
                continue  # features and rows report the missing column
            t = pq.read_table(f, columns=[key, "episode_index", "frame_index"])
            cells = t.column(key).combine_chunks()
            empty = pc.fill_null(pc.binary_length(cells.field("bytes")), 0).to_numpy() == 0
            for r in np.flatnonzero(empty):
                p = cells.field("path")[int(r)].as_py()
                empty[r] = not (p and (ctx.root / str(p)).is_file())
            ep, fr = t.column("episode_index").to_numpy(), t.column("frame_index").to_numpy()
            for e in sorted(set(ep[empty].tolist()) & set(ctx.selected)):
                r = int(np.flatnonzero(empty & (ep == e))[0])
                ctx.add("error", f"no image ({int(np.count_nonzero(empty & (ep == e)))} such rows in the episode)",
                        file=ctx.rel(f), episode=e, frame=int(fr[r]), key=key)
        for e in ctx.selected:
            _decode_ends(ctx, key, e, list(ctx.features[key].get("shape") or []), ctx.data_file(e))


def _check_finite(ctx: Ctx) -> None:
    for key in ctx.keys(*FLOATS):
        for e in ctx.selected:
            col = ctx.column(key, e)
            x = np.zeros((0, 1)) if col is None else col.reshape(len(col), -1)
            bad = ~np.isfinite(x)
            if bad.any():
                ctx.nonfinite.add(key)
                r, c = (int(v[0]) for v in np.nonzero(bad))
                ctx.add("error", f"[{_dim(ctx.features[key].get('names'), c)}] is {x[r, c]} "
                        f"({int(bad.sum())} non-finite values in the episode)", file=ctx.data_file(e), episode=e,
                        frame=r, key=key)


def _check_stats(ctx: Ctx) -> None:
    """meta/stats.json and the per-episode stats of meta/episodes against min/max/mean/count of the rows."""
    keys = [k for k in ctx.keys(*FLOATS) if k in ctx.cols and k not in ctx.nonfinite]
    for k in sorted(set(ctx.keys(*FLOATS)) & ctx.nonfinite):
        ctx.skip(f"{k}: holds non-finite values (see finite)")
    if ctx.keys("video", "image"):
        ctx.skip("image and video features: lerobot computes their stats on sampled frames; not recomputed")
    for e in ctx.selected:
        for key in keys:
            x = ctx.column(key, e)
            if x is not None and len(x):
                stored = {s: ctx.meta_rows[e].get(f"stats/{key}/{s}") for s in STAT_KEYS}
                _compare_stats(ctx, key, stored, x, "meta/episodes", e)
    if not ctx.full:
        ctx.skip("meta/stats.json: it covers every episode and only some were selected")
        return
    try:
        stats = json.loads((ctx.root / "meta" / "stats.json").read_text())
    except (OSError, ValueError) as err:
        ctx.add("error", f"unreadable: {one_line(str(err))}", file="meta/stats.json")
        return
    for key in keys:
        _compare_stats(ctx, key, stats.get(key) or {}, ctx.cols[key], "meta/stats.json", None)


def _compare_stats(ctx: Ctx, key: str, stored: dict[str, Any], x: F64, file: str, e: int | None) -> None:
    x = x.reshape(len(x), -1)
    ref = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x.mean(axis=0), "count": np.array([len(x)], float)}
    mag = np.maximum(np.abs(ref["min"]), np.abs(ref["max"]))
    for s in STAT_KEYS:
        got = np.asarray(stored[s] if stored.get(s) is not None else [], dtype=float).reshape(-1)
        if got.shape != ref[s].shape:
            ctx.add("error", f"stored {s} has {got.size} values, the feature {ref[s].size}", file=file, episode=e,
                    key=key)
            continue
        # min, max and count are exact copies; a mean is a float32 sum: 1e-4 relative, and 1e-6 of the magnitude
        tol = 1e-4 * np.abs(ref[s]) + 1e-6 * mag if s == "mean" else 1e-6 * np.abs(ref[s]) + 1e-12
        if (bad := np.flatnonzero(~(np.abs(got - ref[s]) <= tol))).size:
            c = int(bad[0])
            ctx.add("error", f"{s}[{_dim(ctx.features[key].get('names'), c)}] is {got[c]:.7g}, the data give "
                    f"{ref[s][c]:.7g}" + (f" ({bad.size} dimensions differ)" if bad.size > 1 else ""), file=file,
                    episode=e, key=key)


CHECKS: dict[str, Callable[[Ctx], None]] = {
    "load": _check_load, "features": _check_features, "rows": _check_rows, "videos": _check_videos,
    "images": _check_images, "finite": _check_finite, "stats": _check_stats,
}
