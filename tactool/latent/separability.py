"""How well labels separate in a feature space, as numbers: so the paper's claim ("the VAE separates
tactile patterns that differ little in pixels") can be checked on any dataset, in latent and pixel space.

- silhouette: of the labels, on standardised features reduced by PCA (`pca_dims`), over at most
  `max_points` rows drawn with the seed; in [-1, 1], > 0 when a class lies closer to itself than to others.
- k-NN accuracy on held-out episodes: GroupKFold over the groups (episodes), so no test frame has a
  near-duplicate neighbour from its own episode in the training folds; per fold the features are
  standardised and PCA-reduced on the training rows only, then k nearest neighbours (k=5) vote.
  Balanced accuracy (mean per-class recall) is given too, since contact is often the minority.

`standardize=False` skips the per-value z-scoring (PCA still centres). Z-scoring gives every pixel or
latent value the same weight: in pixel space the static gel background then weighs as much as the imprint,
and in a VAE's latent a value the model barely uses becomes unit-scale noise. Raw distances are what a
t-SNE of the same features sees; report both where it matters.
- chance: the majority class share (what always guessing it scores) and 1 / classes (balanced chance).

A class seen in one episode only cannot be predicted for that episode once it is held out, so labels
such as task need several episodes per class. Float labels with more than `bins` values are binned into
quantile classes (tactool.latent.encode.quantile_bins).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.latent.base import DEFAULT_SIZE
from tactool.latent.cache import LatentCache
from tactool.latent.encode import LatentTable, encode_like, quantile_bins
from tactool.latent.pixels import DEFAULT_SIDE, PixelEncoder

K = 5
FOLDS = 5
PCA_DIMS = 50
MAX_POINTS = 5000


ITERATED_POWER = 2  # sklearn's default of 7 power iterations costs 3x for no visible change in the metrics


def pca(dims: int, seed: int) -> Any:
    """Randomized PCA with few power iterations: the inputs are a few thousand frames of a few thousand
    values, where sklearn's defaults spend most of the time of a t-SNE or a separability run."""
    from sklearn.decomposition import PCA

    return PCA(dims, random_state=seed, svd_solver="randomized", iterated_power=ITERATED_POWER)


def one_blas_thread() -> Any:
    """BLAS on one thread: on a loaded machine OpenBLAS's spinning worker threads slowed these small PCAs
    down by orders of magnitude (minutes instead of seconds), and one thread is fast enough for them."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def as_classes(labels: npt.ArrayLike, bins: int = 4) -> npt.NDArray[np.str_]:
    lab = np.asarray(labels)
    if lab.dtype.kind == "f" and len(np.unique(lab[np.isfinite(lab)])) > bins:
        return quantile_bins(lab, bins)
    return lab.astype(str)


def _pca_dims(n: int, d: int, want: int) -> int:
    return max(1, min(want, d, n - 1))


def separability(latents: npt.ArrayLike, labels: npt.ArrayLike, groups: npt.ArrayLike | None = None, *,
                 seed: int = 0, k: int = K, folds: int = FOLDS, pca_dims: int = PCA_DIMS,
                 max_points: int = MAX_POINTS, bins: int = 4, standardize: bool = True) -> dict[str, Any]:
    """Silhouette and held-out k-NN accuracy of `labels` in the space of `latents` (N, D); `groups`
    (e.g. episode_index) are held out together. Rows with an empty label are left out. Metrics that
    cannot be computed (one class, one group) are None with a `notes` entry saying why."""
    x = np.asarray(latents, np.float64)
    x = x.reshape(len(x), -1)
    y = as_classes(labels, bins)
    g = np.zeros(len(x), np.int64) if groups is None else np.asarray(groups)
    if len(y) != len(x) or len(g) != len(x):
        raise ValueError(f"latents ({len(x)}), labels ({len(y)}) and groups ({len(g)}) differ in length")
    keep = y != ""
    x, y, g = x[keep], y[keep], g[keep]
    classes, counts = np.unique(y, return_counts=True)
    out: dict[str, Any] = {
        "n": len(x), "dims": int(x.shape[1]), "classes": dict(zip(classes.tolist(), counts.tolist(), strict=True)),
        "chance": float(counts.max() / counts.sum()) if len(x) else None,
        "chance_balanced": 1.0 / len(classes) if len(classes) else None,
        "silhouette": None, "knn_accuracy": None, "knn_balanced_accuracy": None,
        "k": k, "pca_dims": _pca_dims(len(x), x.shape[1], pca_dims), "standardize": standardize,
        "groups": len(np.unique(g)), "folds": 0, "seed": seed, "notes": [],
    }
    if len(classes) < 2:
        out["notes"].append(f"one class only ({', '.join(classes.tolist()) or 'none'}): nothing to separate")
        return out
    with one_blas_thread():
        return _metrics(out, x, y, g, classes, seed=seed, k=k, folds=folds, pca_dims=pca_dims,
                        max_points=max_points, standardize=standardize)


def _metrics(out: dict[str, Any], x: Any, y: Any, g: Any, classes: Any, *, seed: int, k: int, folds: int,
             pca_dims: int, max_points: int, standardize: bool) -> dict[str, Any]:
    from sklearn.metrics import balanced_accuracy_score, silhouette_score
    from sklearn.model_selection import GroupKFold
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(x), max_points, replace=False)) if len(x) > max_points else np.arange(len(x))
    xs, ys = x[pick], y[pick]
    if len(np.unique(ys)) >= 2 and len(ys) > len(np.unique(ys)):
        dims = _pca_dims(len(xs), xs.shape[1], pca_dims)
        z = pca(dims, seed).fit_transform(StandardScaler().fit_transform(xs) if standardize else xs)
        out["silhouette"] = float(silhouette_score(z, ys, metric="euclidean"))
    n_groups = len(np.unique(g))
    if n_groups < 2:
        out["notes"].append("one group only: no held-out k-NN (give episode indices as groups)")
        return out
    n_folds = min(folds, n_groups)
    pred = np.empty(len(y), dtype=y.dtype)
    for train, test in GroupKFold(n_splits=n_folds).split(x, y, g):
        dims = _pca_dims(len(train), x.shape[1], pca_dims)
        steps = [StandardScaler()] if standardize else []
        clf = make_pipeline(*steps, pca(dims, seed), KNeighborsClassifier(n_neighbors=min(k, len(train))))
        clf.fit(x[train], y[train])
        pred[test] = clf.predict(x[test])
    unseen = [c for c in classes.tolist() if len(np.unique(g[y == c])) < 2]
    if unseen:
        out["notes"].append(f"classes in one group only, never predictable when held out: {', '.join(unseen)}")
    out["folds"] = n_folds
    out["knn_accuracy"] = float(np.mean(pred == y))
    out["knn_balanced_accuracy"] = float(balanced_accuracy_score(y, pred))
    return out


def compare_with_pixels(table: LatentTable, root: Path | str, labels: npt.ArrayLike, *,
                        groups: npt.ArrayLike | None = None, side: int = DEFAULT_SIDE,
                        cache: LatentCache | Path | str | bool | None = True, seed: int = 0,
                        **kwargs: Any) -> dict[str, dict[str, Any]]:
    """{"latent": ..., "pixels": ...}: `separability` of the same labels for the table's latents and for
    the same frames as downsampled pixels (side x side, from the same input size as the encoder's)."""
    g = table.episode_index if groups is None else groups
    pix = encode_like(table, root, PixelEncoder(size=table.size or DEFAULT_SIZE, side=side), cache=cache)
    return {"latent": separability(table.flat(), labels, g, seed=seed, **kwargs),
            "pixels": separability(pix.flat(), labels, g, seed=seed, **kwargs)}
