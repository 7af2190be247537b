"""Finished single-episode shards (after an existing dataset, for --append) -> one dataset, with lerobot's
aggregate_datasets for the data, videos, episode metadata and stats, then tactool's sidecars."""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from tactool.core.phases import PhaseParams, compute
from tactool.dataset import meta, statsfold
from tactool.dataset import phasefile as phases_io
from tactool.dataset.layout import EPISODE_META, INDEX_COLUMNS, MANIFEST, PHASES, TACTOOL_META
from tactool.dataset.schema import CONTACT_GATE
from tactool.dataset.settings import ConversionSettings, differences, from_manifest
from tactool.errors import DatasetError
from tactool.files import atomic_path, give_default_mode, write_json


def read_manifest(root: Path) -> dict[str, Any]:
    return meta.require_manifest(root, "--append")


def comparable(features: dict[str, Any]) -> dict[str, Any]:
    """Features as what decides whether two episodes fit one dataset: dtype, shape and names (lerobot adds
    codec details and index columns of its own to info.json)."""
    return {k: {"dtype": f["dtype"], "shape": list(f["shape"]), "names": f.get("names")}
            for k, f in features.items() if k not in INDEX_COLUMNS}


def check_compatible(root: Path, manifest: dict[str, Any], settings: ConversionSettings) -> None:
    """New episodes must be made as the dataset's were, or its gate and phases would mean two things."""
    now = settings.recorded_json()
    if now.get("action_mode") == "auto":  # resolved per log; the episodes' features must match the dataset's
        now.pop("action_mode")
    diff = differences({k: v for k, v in from_manifest(manifest).items() if k in now}, now, "in the dataset",
                       skip_unknown=True)
    if diff:
        raise DatasetError(f"{root}: --append: this run's settings differ from the dataset's ({'; '.join(diff)}); "
                           "use the dataset's settings or convert into a new dataset")


def merge(final: Path, base: Path | None, shards: list[Path], records: list[dict[str, Any]],
          manifest: dict[str, Any], phase_params: PhaseParams) -> None:
    """Build the dataset at `final` (which must not exist): base's episodes first, then the shards'."""
    from lerobot.datasets.aggregate import aggregate_datasets

    roots = ([base] if base is not None else []) + shards
    # lerobot draws tqdm bars on stderr for every source; tactool shows its own progress
    with contextlib.redirect_stderr(io.StringIO()):
        aggregate_datasets([f"local/{r.name}" for r in roots], f"local/{final.name}", roots=roots,
                           aggr_root=final)
    give_default_mode(final / "videos")  # lerobot's concatenation leaves its videos 0600
    if base is not None:
        for f in sorted((base / TACTOOL_META).rglob("*")):
            rel = f.relative_to(base)
            if f.is_file() and str(rel) not in (MANIFEST, PHASES):
                (final / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, final / rel)
    for rec in records:
        write_json(final / EPISODE_META.format(index=rec["episode_index"]), rec)
    write_json(final / MANIFEST, manifest)
    restore_data_schema(final)
    _fold_stats(final, roots)
    write_phases(final, phase_params)


def restore_data_schema(root: Path) -> None:
    """aggregate_datasets rewrites data files through pandas, which turns lerobot's fixed-size lists into
    variable lists and drops the `huggingface` schema metadata; give the files back the schema lerobot's
    recorder writes (same values, same row groups)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    from tactool.dataset.edit import write_like
    from tactool.dataset.reader import data_files

    feats = {k: {**v, "shape": tuple(v["shape"])} for k, v in meta.info(root)["features"].items()
             if v["dtype"] != "video"}
    target = get_hf_features_from_features(feats).arrow_schema
    for f in data_files(root):
        pf = pq.ParquetFile(f)
        have = pf.schema_arrow
        want = pa.schema([target.field(n) for n in have.names], metadata=target.metadata)
        if have.equals(want, check_metadata=True):
            continue
        with atomic_path(f) as tmp:
            write_like(pf, pf.read().cast(want), tmp)


def _fold_stats(root: Path, parts: list[Path]) -> None:
    """meta/stats.json folded part by part, aggregate_stats([running, next]), as lerobot's recorder folds
    episode by episode: a shard's stats are its episode's, and an appended-to dataset's are the fold of its
    episodes so far, so a dataset grown by --append gets the stats of one run bit for bit. (aggregate_datasets
    combines all parts at once, which differs in the last bits.)"""
    from lerobot.datasets.io_utils import write_stats

    def stats_of(part: Path) -> dict[str, Any]:
        stats = meta.stats(part)
        if stats is None:
            raise DatasetError(f"{part}: no meta/stats.json")
        return stats

    agg = statsfold.fold(stats_of(p) for p in parts)
    if agg is not None:
        write_stats(_index_stats(root, agg), root)


def _index_stats(root: Path, stats: dict[str, Any]) -> dict[str, Any]:
    """A shard numbers its one episode 0 and its rows from 0, so folded stats of episode_index, index and
    task_index describe the shards, not the dataset: recompute them from the merged rows."""
    from lerobot.datasets.compute_stats import get_feature_stats

    from tactool.dataset.reader import read_columns

    keys: list[str] = [k for k in ("episode_index", "index", "task_index") if k in stats]
    if keys:
        cols = read_columns(root, keys)
        for k in keys:
            stats[k] = get_feature_stats(cols[k].reshape(-1, 1).astype(np.float64), axis=0, keepdims=False)
    return stats


def write_phases(root: Path, params: PhaseParams) -> None:
    from tactool.dataset.reader import read_columns

    if CONTACT_GATE not in meta.info(root)["features"]:
        return
    cols = read_columns(root, [CONTACT_GATE])
    ei, fi = cols["episode_index"].astype(np.int64), cols["frame_index"].astype(np.int64)
    # the float32 values the parquet holds, so readers recomputing phases from it agree
    g = cols[CONTACT_GATE].reshape(len(ei), -1)[:, 0].astype(np.float64)
    phases_io.write(root / PHASES, ei, fi, compute(ei, g, params), params)
