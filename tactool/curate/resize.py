"""`tactool curate resize`: every camera and tactile view of an existing dataset stored at one size, because
stock lerobot policies (Diffusion Policy among them) refuse image features of different shapes.

Resizing means re-encoding, so the dataset is rebuilt through lerobot's own writer, as `convert` writes it:
LeRobotDataset.create with the source's features (the views at (H, W, 3), video info recomputed by lerobot),
fps, robot type and video encoder settings; every frame decoded, fitted (tactool.core.imaging) and added with
the other columns copied from the data parquet; one save_episode per episode with its task. Before anything
is published the written columns are read back and compared with the source's: lerobot's index columns
(timestamp, frame_index, episode_index, index, task_index) and every other non-image column, bit for bit.

The gate columns stay as they are: they were computed at ingest from the raw frames, which a resize cannot
recreate; the manifest's "images" section says so. tactool's sidecars (meta/tactool) are copied, the manifest
gets that section and a provenance entry, info.json keeps its splits. `state_with` also appends contact
values to observation.state in the same pass (tactool/curate/state.py).
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.core.imaging import FITS, Fit, fit_frame
from tactool.core.roles import is_frames, is_image_key
from tactool.curate.provenance import appended, dataset_ref, entry
from tactool.curate.source import Source, load
from tactool.curate.state import StatePlan, manifest_with
from tactool.curate.state import plan as state_plan
from tactool.dataset.layout import INDEX_COLUMNS, INFO, TACTOOL_META
from tactool.dataset.publish import building, check_target, copy_tree
from tactool.dataset.schema import MANIFEST, STATE
from tactool.errors import DatasetError, TactoolError, one_line
from tactool.files import give_default_mode, write_json

# Each tactool tool has a staging folder of its own (tactool.dataset.layout.STAGING_TOOLS); resize uses
# curate's, as every curate command does.
STAGING_TOOL = "curate"
NUMERIC = ("float32", "float64", "int32", "int64", "bool")
Progress = Callable[[int, int], None]  # (frames written, frames in all)


@dataclass
class ResizeResult:
    out: Path
    backup: Path | None
    episodes: int
    frames: int
    size: tuple[int, int]
    fit: Fit
    resized: dict[str, list[int]]  # view -> its stored shape before
    state_with: list[str] = field(default_factory=list)  # items appended in this pass
    state_added: list[str] = field(default_factory=list)  # the names they added
    state_names: list[str] | None = None  # the whole state's, when it changed
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def views(features: dict[str, Any]) -> list[str]:
    """The features resize changes: camera and tactile views stored as video or images."""
    return [k for k, f in features.items() if is_image_key(k) and is_frames(f)]


def resize_dataset(root: Path, out: Path | None, size: tuple[int, int], fit: Fit = "pad", *,
                   state_with: Sequence[str] = (), in_place: bool = False, overwrite: bool = False,
                   progress: Progress | None = None) -> ResizeResult:
    """Write `root` with every camera and tactile view stored at `size` (H, W) to `out` (or in place, keeping
    a backup), `state_with` appended to observation.state; on any failure nothing is published."""
    from tactool.dataset.reader import read_columns

    started = time.perf_counter()
    src = load(root)
    if fit not in FITS:
        raise DatasetError(f"{src.root}: fit {fit!r} is not one of {', '.join(FITS)}")
    if len(size) != 2 or min(size) < 2:
        raise DatasetError(f"{src.root}: size {size} is not (H, W) with both at least 2")
    size = (int(size[0]), int(size[1]))
    feats = src.info["features"]
    resized = views(feats)
    if not resized:
        raise DatasetError(f"{src.root / INFO}: no camera or tactile view (observation.images.*, "
                           "observation.tactile.*) stored as video or images")
    sp = state_plan(src, state_with) if state_with else None
    target = check_target(src.root, out, in_place=in_place, overwrite=overwrite)
    frame_keys = [k for k, f in feats.items() if is_frames(f)]
    carried = _carried(src)
    new_feats = _features(feats, resized, size, sp)
    rgb, notes = _encoder(src)
    notes += [f"{k} is not a camera or tactile view: stored at its own size, re-encoded"
              for k in frame_keys if k not in resized]
    cols = read_columns(src.root, [*carried, *INDEX_COLUMNS])
    bounds = _episode_rows(src, cols)
    expect = dict(cols)
    if sp is not None:
        expect[STATE] = sp.values(cols)
    say = progress or (lambda _done, _total: None)
    total = int(bounds[-1])
    with building(target, STAGING_TOOL, "the resized dataset", in_place=in_place, create=False) as pub:
        ds = _create(src, pub.staging, target.name, new_feats, rgb)
        e = done = 0
        try:
            _register_tasks(src, ds)
            say(0, total)
            for e in range(src.n):
                a, b = int(bounds[e]), int(bounds[e + 1])
                done = _write_episode(src, ds, e, frame_keys, resized, size, fit,
                                      {k: expect[k][a:b] for k in carried}, done, total, say)
                ds.save_episode()
            ds.finalize()
        except BaseException as err:
            _close_quietly(ds)
            if isinstance(err, ValueError | RuntimeError) and not isinstance(err, TactoolError):
                # lerobot's frame checks and its encoders raise these
                raise DatasetError(f"{src.root}: episode {e}: lerobot's writer failed: {one_line(str(err))}") from err
            raise
        _check_written(src, pub.staging, expect, carried)
        give_default_mode(pub.staging / "videos")  # lerobot's concatenation leaves its videos 0600
        before = _finish(src, pub.staging, resized, size, fit, sp)
    return ResizeResult(target, pub.backup, src.n, total, size, fit, before,
                        list(sp.items) if sp else [], sp.added if sp else [], sp.names if sp else None,
                        time.perf_counter() - started, notes)


def _carried(src: Source) -> list[str]:
    """The non-image features copied from the data parquet (all of them but lerobot's index columns)."""
    feats = src.info["features"]
    out = [k for k, f in feats.items() if k not in INDEX_COLUMNS and not is_frames(f)]
    if bad := [f"{k} ({feats[k].get('dtype')})" for k in out if feats[k].get("dtype") not in NUMERIC]:
        raise DatasetError(f"{src.root / INFO}: {', '.join(bad)}: only numeric features can be carried over")
    return out


def _features(feats: dict[str, Any], resized: list[str], size: tuple[int, int],
              sp: StatePlan | None) -> dict[str, dict[str, Any]]:
    """The features for LeRobotDataset.create: lerobot's index columns left to it, shapes as tuples (its
    frame check compares tuples), the views at (H, W, 3), and video info dropped, which lerobot recomputes
    from the first episode's files."""
    out: dict[str, dict[str, Any]] = {}
    for k, f in feats.items():
        if k in INDEX_COLUMNS:
            continue
        spec = {n: copy.deepcopy(v) for n, v in f.items() if not (n == "info" and f.get("dtype") == "video")}
        spec["shape"] = (size[0], size[1], 3) if k in resized else tuple(int(x) for x in f["shape"])
        out[k] = spec
    if sp is not None:
        out[STATE] = {**sp.feature, "shape": tuple(sp.feature["shape"])}
    return out


def _encoder(src: Source) -> tuple[Any, list[str]]:
    """The source's video encoder settings (lerobot reads them from a video feature's info), one for all
    videos, as lerobot's writer has; a note when the source's videos were encoded differently."""
    from lerobot.configs import encoder_config_from_video_info

    keys = src.video_keys()
    if not keys:
        return None, []
    configs = {k: encoder_config_from_video_info(src.info["features"][k].get("info")) for k in keys}
    first = configs[keys[0]]
    other = [k for k in keys[1:] if configs[k] != first]
    return first, ([f"videos were encoded with different settings; all are re-encoded with those of {keys[0]} "
                    f"(not those of {', '.join(other)})"] if other else [])


def _episode_rows(src: Source, cols: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.int64]:
    """Row bounds of each episode in the columns (sorted by episode, frame); every frame once, in order."""
    ei = cols["episode_index"].astype(np.int64)
    fi = cols["frame_index"].astype(np.int64)
    bounds = np.searchsorted(ei, np.arange(src.n + 1)).astype(np.int64)
    if bounds[-1] != len(ei):
        raise DatasetError(f"{src.root / 'data'}: rows of episodes that meta/episodes does not list")
    for e in range(src.n):
        a, b = bounds[e], bounds[e + 1]
        if b - a != src.length(e) or not np.array_equal(fi[a:b], np.arange(b - a)):
            raise DatasetError(f"{src.root / 'data'}: episode {e} has {b - a} rows, not frames 0..{src.length(e) - 1} "
                               "once each")
    return bounds


def _create(src: Source, root: Path, name: str, features: dict[str, dict[str, Any]], rgb: Any) -> Any:
    """lerobot's writer as `convert` sets it up: tactool's encoder that never drops a frame, the cores shared
    among the videos, the source's fps, robot type and file sizes."""
    from tactool.dataset import lerobot_compat
    from tactool.dataset.writer import available_cores

    lerobot_compat.quiet_encoders()
    n_videos = sum(1 for f in features.values() if f["dtype"] == "video")
    n_images = sum(1 for f in features.values() if f["dtype"] == "image")
    info = src.info
    return lerobot_compat.dataset_class().create(
        repo_id=f"local/{name}", fps=int(info["fps"]), features=features, root=root,
        robot_type=info.get("robot_type"), use_videos=True, video_backend=lerobot_compat.video_backend(),
        rgb_encoder=rgb, streaming_encoding=True, encoder_threads=max(1, available_cores() // max(1, n_videos)),
        image_writer_threads=4 if n_images else 0, video_files_size_in_mb=info.get("video_files_size_in_mb"),
        data_files_size_in_mb=info.get("data_files_size_in_mb"))


def _register_tasks(src: Source, ds: Any) -> None:
    """The source's task table, in its order, before any episode: lerobot numbers tasks as it first sees
    them, which would renumber task_index where the source's order differs."""
    from tactool.dataset.reader import tasks

    have = tasks(src.root)
    if have:
        ds.meta.save_episode_tasks(have)


def _write_episode(src: Source, ds: Any, e: int, frame_keys: list[str], resized: list[str], size: tuple[int, int],
                   fit: Fit, rows: dict[str, npt.NDArray[Any]], done: int, total: int, say: Progress) -> int:
    """Add one episode's frames to the writer; returns the frames written so far."""
    from tactool.dataset import lerobot_compat
    from tactool.dataset.frames import episode_frames

    feats = ds.meta.features
    shapes = {k: tuple(feats[k]["shape"]) for k in rows}
    dtypes = {k: np.dtype(feats[k]["dtype"]) for k in rows}
    task = src.task(e)
    n = src.length(e)
    with ExitStack() as stack:
        its: dict[str, Iterator[npt.NDArray[np.uint8]]] = {}
        for k in frame_keys:
            gen = episode_frames(src.root, k, src.episodes[e])
            stack.callback(gen.close)
            its[k] = gen
        for i in range(n):
            frame: dict[str, Any] = {}
            for k, it in its.items():
                img = next(it)
                frame[k] = fit_frame(img, size, fit) if k in resized else img
            for k, v in rows.items():
                frame[k] = np.asarray(v[i], dtype=dtypes[k]).reshape(shapes[k])
            frame["task"] = task
            ds.add_frame(frame)
            done += 1
            say(done, total)
    if lerobot_compat.buffered_frames(ds) != n:
        raise DatasetError(f"{src.root}: episode {e}: {lerobot_compat.buffered_frames(ds)} frames buffered, "
                           f"it has {n}")
    return done


def _close_quietly(ds: Any) -> None:
    """Stop the writer's encoders after a failure; the staging folder is deleted, so errors here do not matter."""
    try:
        ds.clear_episode_buffer()
        ds.finalize()
    except Exception:
        pass


def _check_written(src: Source, staged: Path, expect: dict[str, npt.NDArray[Any]], carried: list[str]) -> None:
    """The written rows against the source's: index columns identical, every carried column bit for bit."""
    from tactool.dataset.reader import read_columns

    got = read_columns(staged, [*carried, *INDEX_COLUMNS])
    for k in [*INDEX_COLUMNS, *carried]:
        a, b = got[k], np.asarray(expect[k], dtype=got[k].dtype)  # float32 values are exact in float64
        if a.shape != b.shape or not np.array_equal(a, b, equal_nan=True):
            raise DatasetError(f"{staged}: the rewritten column {k} differs from the source's {src.root}; "
                               "nothing published")


def _finish(src: Source, staged: Path, resized: list[str], size: tuple[int, int], fit: Fit,
            sp: StatePlan | None) -> dict[str, list[int]]:
    """info.json's splits and extra keys back, tactool's sidecars copied, the manifest extended; returns each
    view's stored shape before."""
    from tactool.dataset.writer import images_section

    info = {**src.info, **_read_info(staged)}  # lerobot's account of what it wrote, the source's extra keys kept
    info["splits"] = src.info.get("splits") or info.get("splits")
    write_json(staged / INFO, info, "lerobot")
    if (src.root / TACTOOL_META).is_dir():
        copy_tree(src.root / TACTOOL_META, staged / TACTOOL_META, {os.path.relpath(MANIFEST, TACTOOL_META)})
    man = copy.deepcopy(src.manifest)
    before = {k: list(src.info["features"][k]["shape"]) for k in resized}
    # "resized_from" names the views whose stored frames are no longer those the gate was computed from
    man["images"] = {**images_section(size, fit), "resized_from": before}
    if sp is not None:
        man = manifest_with(man, sp)
    args: dict[str, Any] = {"size": list(size), "fit": fit, **({"state_with": list(sp.items)} if sp else {})}
    result: dict[str, Any] = {"resized": sorted(resized), **({"state_added": sp.added} if sp else {})}
    step = entry("resize", args, [dataset_ref(src.root, src.info, src.manifest)], result)
    write_json(staged / MANIFEST, appended(man, step))
    return before


def _read_info(root: Path) -> dict[str, Any]:
    from tactool.dataset.meta import info

    return info(root)
