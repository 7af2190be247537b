"""`tactool tsne`: latents (from a dataset through an encoder, or a latents parquet) -> DIR/embedding.parquet,
DIR/tsne.png and DIR/separability.json (the labels' separability in latent space and in pixel space)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.errors import DatasetError, TactoolError
from tactool.files import atomic_path, finite, write_json
from tactool.latent.tsne import TsneOptions, embed, is_categorical, plot_tsne, subsample

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass(frozen=True)
class TsneRun:
    label: str = "phase"
    encoder: str = "tactool"
    weights: Path | None = None  # None with encoder "tactool": train one into OUT/vae (reused when there)
    sides: tuple[str, ...] = ("left", "right")
    every: int | None = None  # None: a stride that keeps about 2 x max_points frames
    tsne: TsneOptions = field(default_factory=TsneOptions)
    pixels_side: int = 32
    cache: bool = True
    vae_epochs: int = 30


def _stride(root: Path, sides: int, max_points: int) -> int:
    from tactool.dataset.reader import episodes_table

    total = sum(int(r["length"]) for r in episodes_table(root)) * sides
    return max(1, math.ceil(total / (2 * max_points)))


def _vae(root: Path, out: Path, opts: TsneRun, progress: Progress | None) -> Path:
    """The tactool VAE to encode with: --weights, or one trained on this dataset into OUT/vae."""
    from tactool.latent.cache import dataset_fingerprint
    from tactool.latent.tactile_vae import train_vae

    if opts.weights is not None:
        return opts.weights
    vae = out / "vae"
    cfg = vae / "config.json"
    if cfg.is_file():
        try:
            if json.loads(cfg.read_text()).get("dataset", {}).get("fingerprint") == dataset_fingerprint(root):
                return vae
        except ValueError:
            pass
    train_vae(root, vae, epochs=opts.vae_epochs, seed=opts.tsne.seed,
              progress=None if progress is None else (lambda d, t: progress("train tactool VAE", d, t)))
    return vae


def run_tsne(source: Path, out: Path, opts: TsneRun | None = None,
             progress: Progress | None = None) -> dict[str, Any]:
    """Everything `tactool tsne` writes; returns the summary it prints."""
    from tactool.dataset.reader import is_dataset
    from tactool.latent.encode import encode_dataset, label_values, read_latents
    from tactool.latent.encoders import make_encoder
    from tactool.latent.separability import compare_with_pixels, separability

    opts = opts or TsneRun()
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if source.is_file() and source.suffix == ".parquet":
        table = read_latents(source)
        root = Path(table.dataset)
        have_root = is_dataset(root)
    elif is_dataset(source):
        root, have_root = source, True
        weights = _vae(root, out, opts, progress) if opts.encoder == "tactool" else opts.weights
        enc = make_encoder(opts.encoder, weights)
        every = opts.every or _stride(root, len(opts.sides), opts.tsne.max_points)
        table = encode_dataset(root, enc, sides=opts.sides, every=every, cache=opts.cache,
                               progress=None if progress is None else (lambda d, t: progress("encode", d, t)))
    else:
        raise TactoolError(f"{source}: neither a LeRobot dataset folder nor a latents .parquet file")
    if not have_root and opts.label not in table.labels:
        raise DatasetError(f"{source}: its dataset {root} is not there, and the file holds no {opts.label!r} "
                           f"label (it holds {', '.join(table.labels) or 'none'})")
    labels = table.labels[opts.label] if opts.label in table.labels else label_values(table, root, opts.label)
    if len(table) < 5:
        raise TactoolError(f"{source}: {len(table)} frames selected; t-SNE needs at least 5")

    idx = subsample(len(table), opts.tsne.max_points, opts.tsne.seed)
    t0 = time.perf_counter()
    if progress is not None:
        progress("t-SNE", 0, 1)
    xy, backend = embed(table.flat()[idx], opts.tsne)
    tsne_seconds = time.perf_counter() - t0
    if progress is not None:
        progress("t-SNE", 1, 1)
    lab = np.asarray(labels)[idx]
    _write_embedding(out / "embedding.parquet", xy, lab, table, idx)

    thumb = _thumbnails(root, table, idx) if have_root else None
    title = f"{encoder_name(table.encoder_key)} latents of tactile frames, by {opts.label}"
    fig = plot_tsne(xy, lab.tolist(), out / "tsne", thumb=thumb, title=title, label_name=opts.label)

    if progress is not None:
        progress("separability", 0, 1)
    sep: dict[str, Any]
    if have_root:
        sep = compare_with_pixels(table, root, labels, side=opts.pixels_side, cache=opts.cache,
                                  seed=opts.tsne.seed)
    else:
        sep = {"latent": separability(table.flat(), labels, table.episode_index, seed=opts.tsne.seed),
               "pixels": None}
    report = {
        "label": opts.label, "categorical": is_categorical(lab.tolist()), "encoder": table.encoder_key,
        "dataset": str(root), "frames": len(table), "points": len(idx), "latent_shape": list(table.latent_shape),
        "pixels_side": opts.pixels_side, **sep,
        "tsne": {"backend": backend, "perplexity": opts.tsne.perplexity, "seed": opts.tsne.seed,
                 "pca_dims": opts.tsne.pca_dims, "seconds": round(tsne_seconds, 2)},
    }
    write_json(out / "separability.json", finite(report))
    if progress is not None:
        progress("separability", 1, 1)
    return {"out": str(out), "frames": len(table), "points": len(idx), "encoder": table.encoder_key,
            "computed": table.computed, "label": opts.label,
            "files": {"embedding": str(out / "embedding.parquet"), "figure": str(fig[0]),
                      "separability": str(out / "separability.json")},
            "latent": _headline(sep["latent"]), "pixels": _headline(sep["pixels"]) if sep["pixels"] else None,
            "seconds": round(time.perf_counter() - started, 2)}


def encoder_name(key: str) -> str:
    """The encoder's name from its cache key (the key starts with it)."""
    from tactool.latent.encoders import ENCODER_NAMES

    for name in sorted(ENCODER_NAMES, key=len, reverse=True):
        if key.startswith(name):
            return {"tactool": "tactool VAE", "wan": "Wan VAE", "diffusers-kl": "KL VAE"}.get(name, name)
    return key


def _headline(sep: dict[str, Any]) -> dict[str, Any]:
    return {k: sep.get(k) for k in ("silhouette", "knn_accuracy", "knn_balanced_accuracy", "chance")}


def _write_embedding(path: Path, xy: npt.NDArray[np.float64], lab: npt.NDArray[Any], table: Any,
                     idx: npt.NDArray[np.int64]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    label = pa.array(lab.astype(np.float64)) if lab.dtype.kind == "f" else pa.array(lab.astype(str).tolist())
    t = pa.table({"x": pa.array(xy[:, 0]), "y": pa.array(xy[:, 1]), "label": label,
                  "episode_index": pa.array(table.episode_index[idx], pa.int64()),
                  "frame_index": pa.array(table.frame_index[idx], pa.int64()),
                  "side": pa.array(table.side[idx].astype(str).tolist())})
    with atomic_path(path) as tmp:
        pq.write_table(t, tmp)


def _thumbnails(root: Path, table: Any, idx: npt.NDArray[np.int64]) -> Callable[[int], Any]:
    """Point i of the embedding -> its tactile frame, decoded from the dataset (only for the few drawn)."""
    from tactool.dataset.frames import frame_at
    from tactool.dataset.reader import episodes_table
    from tactool.latent.selection import tactile_keys

    rows = {int(r["episode_index"]): r for r in episodes_table(root)}
    keys = tactile_keys(root, list(dict.fromkeys(table.side.tolist())), table.keys or None)

    def thumb(i: int) -> Any:
        j = int(idx[i])
        try:
            return frame_at(root, keys[str(table.side[j])], rows[int(table.episode_index[j])],
                            int(table.frame_index[j]))
        except (DatasetError, KeyError, OSError):
            return None  # a figure without one thumbnail beats no figure

    return thumb
