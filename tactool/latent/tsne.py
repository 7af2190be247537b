"""t-SNE of tactile latents and the paper's figure: points coloured by label, a representative tactile
thumbnail beside each cluster (Dream-Tac, Fig. t-sne).

PCA first (to 50 dimensions by default): t-SNE's neighbour search is the cost, and it is far cheaper in 50
dimensions than in the thousands a VAE latent has, with the same neighbourhoods for all practical purposes.
openTSNE (FFT-accelerated, several times faster on 10k points) is used when installed, else scikit-learn.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.errors import TactoolError

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
BACKENDS = ("auto", "opentsne", "sklearn")
MAX_CATEGORIES = 20  # beyond this a label is drawn without a legend entry per value
MAX_THUMBS = 8


@dataclass(frozen=True)
class TsneOptions:
    perplexity: float = 30.0
    seed: int = 0
    pca_dims: int = 50
    backend: str = "auto"
    max_points: int = 10_000


def has_opentsne() -> bool:
    try:
        import openTSNE  # noqa: F401
    except ImportError:
        return False
    return True


def subsample(n: int, max_points: int, seed: int) -> npt.NDArray[np.int64]:
    """At most max_points of n indices, seeded, in their original order."""
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False)).astype(np.int64)


def reduce(x: npt.NDArray[Any], dims: int, seed: int) -> F64:
    """Standardised PCA to at most `dims` dimensions (no-op when there are fewer)."""
    from tactool.latent.separability import one_blas_thread, pca

    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    x = x - x.mean(axis=0)
    scale = x.std(axis=0)
    x = x / np.where(scale > 0, scale, 1.0)
    k = min(dims, x.shape[1], max(1, len(x) - 1))
    if k >= x.shape[1]:
        return x
    with one_blas_thread():
        return np.asarray(pca(k, seed).fit_transform(x))


def embed(x: npt.NDArray[Any], opts: TsneOptions = TsneOptions()) -> tuple[F64, str]:
    """(N x 2 embedding, backend used). Deterministic for a seed."""
    if opts.backend not in BACKENDS:
        raise TactoolError(f"--backend {opts.backend!r}: choose one of {', '.join(BACKENDS)}")
    n = len(x)
    if n < 5:
        raise TactoolError(f"t-SNE needs at least 5 points, got {n}")
    xr = reduce(x, opts.pca_dims, opts.seed)
    perplexity = min(opts.perplexity, (n - 1) / 3)  # both libraries refuse a perplexity near n
    backend = opts.backend
    if backend == "auto":
        backend = "opentsne" if has_opentsne() else "sklearn"
    if backend == "opentsne":
        if not has_opentsne():
            raise TactoolError("--backend opentsne: openTSNE is not installed (pip install openTSNE)")
        import openTSNE

        emb = openTSNE.TSNE(perplexity=perplexity, random_state=opts.seed, initialization="pca",
                            n_jobs=1, verbose=False).fit(xr)
        return np.asarray(emb, dtype=np.float64), backend
    from sklearn.manifold import TSNE

    emb = TSNE(n_components=2, perplexity=perplexity, init="pca", learning_rate="auto",
               random_state=opts.seed).fit_transform(xr)
    return np.asarray(emb, dtype=np.float64), backend


def is_categorical(labels: Sequence[Any]) -> bool:
    """Text, integers and booleans are categories; floats with many values are a continuous colour scale."""
    arr = np.asarray(labels)
    return arr.dtype.kind not in "fc" or len(np.unique(arr)) <= MAX_CATEGORIES


def representatives(xy: F64, labels: Sequence[Any], k: int = 15) -> dict[str, int]:
    """label -> the point most typical of it: the one whose k nearest neighbours in the embedding carry its
    label most often (ties: the tighter neighbourhood). A cluster's median would land between clusters when
    a label forms several."""
    from sklearn.neighbors import NearestNeighbors

    arr = np.asarray([str(v) for v in labels])
    kk = min(k + 1, len(xy))
    dist, nb = NearestNeighbors(n_neighbors=kk).fit(xy).kneighbors(xy)
    purity = (arr[nb[:, 1:]] == arr[:, None]).mean(axis=1) if kk > 1 else np.ones(len(xy))
    spread = dist[:, 1:].mean(axis=1) if kk > 1 else np.zeros(len(xy))
    out: dict[str, int] = {}
    for lab in _order(arr):
        idx = np.flatnonzero(arr == lab)
        best = np.lexsort((spread[idx], -purity[idx]))[0]
        out[lab] = int(idx[best])
    return out


def _order(arr: npt.NDArray[Any]) -> list[str]:
    """Categories by size, largest first (ties by name), so legends and thumbnails favour the main clusters."""
    values, counts = np.unique(arr, return_counts=True)
    return [str(v) for _, v in sorted(zip(-counts, values, strict=True))]


def plot_tsne(xy: F64, labels: Sequence[Any], out: Path, *, thumb: Callable[[int], U8 | None] | None = None,
              title: str = "", label_name: str = "label", formats: Sequence[str] = ("png",)) -> list[Path]:
    """The figure: a scatter coloured by label, and beside each of the largest clusters its representative
    tactile frame with a line to the point it shows."""
    import matplotlib
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    from tactool.plotting import new_figure, save_figure, styled

    with styled():
        fig = new_figure(7.0, 6.0)
        ax = fig.add_subplot(1, 1, 1)
        picks: dict[str, int]
        edge: dict[str, Any] = {}
        if is_categorical(labels):
            arr = np.asarray([str(v) for v in labels])
            cats = _order(arr)
            cmap = matplotlib.colormaps["tab10" if len(cats) <= 10 else "tab20"]
            for i, lab in enumerate(cats):
                idx = arr == lab
                color = cmap(i % cmap.N)
                edge[lab] = color
                ax.scatter(xy[idx, 0], xy[idx, 1], s=6, alpha=0.75, color=color, linewidths=0,
                           label=lab if i < MAX_CATEGORIES else None)
            ax.legend(title=label_name, markerscale=3, fontsize=8, loc="best", frameon=False)
            picks = {k: v for k, v in list(representatives(xy, labels).items())[:MAX_THUMBS]}
            members = {lab: np.flatnonzero(arr == lab) for lab in picks}
        else:
            vals = np.asarray(labels, dtype=np.float64)
            sc = ax.scatter(xy[:, 0], xy[:, 1], s=6, c=vals, cmap="viridis", linewidths=0)
            fig.colorbar(sc, ax=ax, label=label_name)
            order = np.argsort(vals, kind="stable")
            picks = {f"q{int(q * 100)}": int(order[int(q * (len(order) - 1))]) for q in (0.05, 0.5, 0.95)}
            members = {lab: np.array([i]) for lab, i in picks.items()}
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        span = np.maximum(hi - lo, 1e-9)
        ax.set_xlim(lo[0] - 0.25 * span[0], hi[0] + 0.25 * span[0])  # room for the thumbnails inside
        ax.set_ylim(lo[1] - 0.25 * span[1], hi[1] + 0.25 * span[1])
        if thumb is not None:
            centre = (lo + hi) / 2
            placed: list[F64] = []
            for lab, i in picks.items():
                img = thumb(i)
                if img is None:
                    continue
                away = (xy[i] - centre) / span
                norm = float(np.linalg.norm(away))
                away = away / norm if norm > 0.05 else np.array([0.0, 1.0])  # a central cluster: above it
                # just beyond the far edge of its own cluster, in normalised units, so it hides no point of it
                mine = (xy[members[lab]] - xy[i]) / span
                reach = float(max(0.0, (mine @ away).max())) + 0.1
                at = _free_spot(xy[i], away, reach, span, lo, hi, placed)
                placed.append(at)
                box = AnnotationBbox(OffsetImage(img, zoom=_zoom(img)), tuple(xy[i]), xybox=tuple(at),
                                     xycoords="data", boxcoords="data", frameon=True, pad=0.2,
                                     bboxprops={"edgecolor": edge.get(lab, "#404040"), "linewidth": 1.5},
                                     arrowprops={"arrowstyle": "-", "color": edge.get(lab, "#404040"), "lw": 1})
                ax.add_artist(box)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlabel("t-SNE 1")
        ax.set_ylabel("t-SNE 2")
        if title:
            ax.set_title(title)
        return save_figure(fig, out, list(formats))


def _free_spot(p: F64, away: F64, reach: float, span: F64, lo: F64, hi: F64, placed: list[F64]) -> F64:
    """Where a thumbnail goes: `reach` beyond its point along `away`, turned or pushed further out until it
    keeps clear of the thumbnails already placed (they are about 0.15 of the plot wide)."""
    best = p + away * reach * span
    for extra in (0.0, 0.12, 0.24):
        for turn in (0.0, 0.5, -0.5, 1.0, -1.0, 1.6, -1.6):
            c, s = np.cos(turn), np.sin(turn)
            d = np.array([c * away[0] - s * away[1], s * away[0] + c * away[1]])
            at = np.clip(p + d * (reach + extra) * span, lo - 0.17 * span, hi + 0.17 * span)
            if all(np.abs((at - q) / span).max() > 0.2 for q in placed):
                return np.asarray(at, dtype=np.float64)
    return np.asarray(np.clip(best, lo - 0.17 * span, hi + 0.17 * span), dtype=np.float64)


def _zoom(img: U8) -> float:
    """Thumbnails about 56 px on their long side at the figure's dpi (the frames may be any size)."""
    return 56.0 / max(img.shape[:2])
