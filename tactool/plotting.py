"""matplotlib figures without pyplot: plain `Figure` objects on the Agg canvas (no global state, no GUI) in
tactool's publication style, saved reproducibly.

The style is applied through an rc context that a module lock serialises, so concurrent callers cannot see
each other's settings.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FORMATS = ("png", "svg", "pdf")
DPI = 200

_LOCK = threading.Lock()
_RC: dict[Any, Any] = {
    "font.size": 9,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "legend.fontsize": 7.5,
    "legend.title_fontsize": 7.5,
    "axes.linewidth": 0.8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.linewidth": 0.4,
    "grid.alpha": 0.45,
    "lines.linewidth": 1.3,
    "xtick.major.width": 0.8,
    "ytick.major.width": 0.8,
    "mathtext.fontset": "dejavusans",
    # Type 42 (TrueType) instead of Type 3 fonts: ACM and IEEE submission checks reject Type 3.
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "svg.fonttype": "path",
    "svg.hashsalt": "tactool",  # stable element ids, so SVGs diff cleanly between runs
}
# No creation dates: the same data gives byte-identical PDF/SVG files.
_METADATA: dict[str, dict[str, Any] | None] = {"png": None, "svg": {"Date": None}, "pdf": {"CreationDate": None}}


def check_formats(formats: Sequence[str]) -> list[str]:
    """Lower-cased, de-duplicated formats; ValueError for any outside png/svg/pdf."""
    if isinstance(formats, str):
        formats = (formats,)
    out: list[str] = []
    for fmt in formats:
        f = fmt.lower().lstrip(".")
        if f not in FORMATS:
            raise ValueError(f"unsupported figure format {fmt!r} (choose from {', '.join(FORMATS)})")
        if f not in out:
            out.append(f)
    if not out:
        raise ValueError("no figure format given")
    return out


@contextmanager
def styled() -> Iterator[None]:
    import matplotlib

    with _LOCK, matplotlib.rc_context(_RC):
        yield


def new_figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, out_stem: Path, formats: list[str]) -> list[Path]:
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    try:
        for fmt in formats:
            path = out_stem.with_suffix("." + fmt)
            fig.savefig(path, format=fmt, dpi=DPI, metadata=_METADATA[fmt], facecolor="white")
            paths.append(path)
    finally:
        fig.clear()  # drop artists now; nothing else references the figure once we return
    return paths
