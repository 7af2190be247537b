"""Publication figures of the contact gate: rho histogram, rho -> g curve and per-episode rho/g panels.

Figures are made, styled and saved through tactool.plotting (Agg `Figure` objects, no pyplot state, no GUI).
rho is drawn in units of 1e-3 throughout so the axes and the parameters m, s read as small plain numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from tactool.core.gate import GateParams, gate
from tactool.plotting import check_formats, new_figure, save_figure, styled

if TYPE_CHECKING:
    from matplotlib.axes import Axes

MAX_PANELS = 50
RHO_COLOR = "#1f77b4"  # blue: rho, left axis
GATE_COLOR = "#d62728"  # red: g, right axis
MEDIAN_COLOR = "#404040"
P90_COLOR = "#ff7f0e"
P99_COLOR = "#9467bd"
OTHER_COLORS = ("#1f77b4", "#2ca02c", "#8c564b", "#7f7f7f", "#e377c2")
OTHER_STYLES = ("--", "-.", ":")
SCALE = 1e3
RHO_LABEL = r"tactile change $\rho_t$ [$\times 10^{-3}$]"


def _clean(rho: npt.ArrayLike | None) -> npt.NDArray[np.float64]:
    if rho is None:
        return np.zeros(0)
    r = np.asarray(rho, dtype=np.float64).ravel()
    return r[np.isfinite(r)]


def _no_data(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="#777777")


def rho_histogram(
    rho: npt.ArrayLike,
    params: GateParams,
    out_stem: Path,
    formats: Sequence[str] = ("png",),
    title: str | None = None,
) -> list[Path]:
    """Histogram of rho (pass the t >= 1 values) with its median, p90 and the gate midpoint m marked."""
    fmts = check_formats(formats)
    r = _clean(rho)
    with styled():
        fig = new_figure(3.6, 2.6)
        ax = fig.add_subplot()
        ax.grid(axis="x", visible=False)
        hi = max(params.m + 2 * params.s, 1e-6)
        if r.size:
            med, p90, p995 = (float(v) for v in np.quantile(r, [0.5, 0.9, 0.995]))
            # The tail of rho is long (contact transients); cut the axis at p99.5 so the bulk stays visible.
            hi = max(p995, p90, hi) * 1.1
            lo = min(0.0, float(r.min()))
            bins = (np.linspace(lo, hi, 61) * SCALE).tolist()
            ax.hist(r[r <= hi] * SCALE, bins=bins, color=RHO_COLOR, alpha=0.8, edgecolor="white", linewidth=0.3)
            ax.axvline(med * SCALE, color=MEDIAN_COLOR, ls="--", lw=1.1, label=f"median {med * SCALE:.2f}")
            ax.axvline(p90 * SCALE, color=P90_COLOR, ls="-.", lw=1.1, label=f"p90 {p90 * SCALE:.2f}")
            hidden = int((r > hi).sum())
            if hidden:
                ax.text(0.98, 0.03, f"{hidden:,} beyond axis", transform=ax.transAxes, ha="right", va="bottom",
                        fontsize=6.5, color="#777777")
        else:
            lo = 0.0
            _no_data(ax, r"no $\rho_t$ values")
        ax.axvline(params.m * SCALE, color=GATE_COLOR, ls=":", lw=1.4, label=f"gate m {params.m * SCALE:.2f}")
        ax.set_xlim(lo * SCALE, hi * SCALE)
        ax.set_xlabel(RHO_LABEL)
        ax.set_ylabel("frames")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)
        ax.legend(loc="upper right", title=f"n = {r.size:,}  [×10⁻³]", framealpha=0.9, edgecolor="none")
        if title:
            ax.set_title(title)
        return save_figure(fig, out_stem, fmts)


def _params_label(p: GateParams) -> str:
    return f"m={p.m * SCALE:.3g}, s={p.s * SCALE:.3g}, k={p.k:g}"


def gate_curve(
    rho: npt.ArrayLike | None,
    params: GateParams,
    out_stem: Path,
    formats: Sequence[str] = ("png",),
    others: Sequence[tuple[str, GateParams]] = (),
    title: str | None = None,
) -> list[Path]:
    """The rho -> g curve, with the data's median/p90/p99 marked on it and optional comparison curves."""
    fmts = check_formats(formats)
    r = _clean(rho)
    top = params.m + 4 * params.s
    quantiles: list[tuple[str, float, str, str]] = []
    if r.size:
        med, p90, p99 = (float(v) for v in np.quantile(r, [0.5, 0.9, 0.99]))
        top = max(1.5 * p99, top)  # past p99, not so far that the sigmoid is squeezed to the left
        quantiles = [("median", med, MEDIAN_COLOR, "o"), ("p90", p90, P90_COLOR, "s"), ("p99", p99, P99_COLOR, "^")]
    x = np.linspace(0.0, top, 800)
    with styled():
        fig = new_figure(3.6, 2.6)
        ax = fig.add_subplot()
        for y, ls in ((params.g_min, "--"), (params.g_max, "--"), (0.5, ":")):
            ax.axhline(y, ls=ls, color="#999999", lw=0.6, zorder=1)
        # Labelled just outside the right edge, where no curve or marker can cover them.
        for y, name in ((params.g_min, r"$g_{\min}$"), (params.g_max, r"$g_{\max}$")):
            ax.text(1.01, y, name, transform=ax.get_yaxis_transform(), fontsize=7, color="#666666", va="center",
                    clip_on=False)
        for i, (name, p) in enumerate(others):
            ax.plot(x * SCALE, gate(x, p), color=OTHER_COLORS[i % len(OTHER_COLORS)],
                    ls=OTHER_STYLES[i % len(OTHER_STYLES)], lw=1.2, label=f"{name} ({_params_label(p)})", zorder=2)
        ax.plot(x * SCALE, gate(x, params), color=GATE_COLOR, lw=1.8, label=_params_label(params), zorder=3)
        for name, q, color, marker in quantiles:
            gq = float(gate(q, params))
            ax.vlines(q * SCALE, 0, gq, color=color, ls=":", lw=0.9, zorder=2)
            ax.plot([q * SCALE], [gq], marker=marker, ls="none", color=color, ms=5, mec="white", mew=0.6, zorder=4,
                    label=f"{name} {q * SCALE:.2f}")
        ax.set_xlim(0, top * SCALE)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel(RHO_LABEL)
        ax.set_ylabel(r"contact gate $g_t$")
        ax.legend(loc="lower right", framealpha=0.9, edgecolor="none", title="[×10⁻³]")
        if title:
            ax.set_title(title)
        return save_figure(fig, out_stem, fmts)


def episode_panels(
    episodes: Sequence[tuple[str, npt.ArrayLike, npt.ArrayLike]],
    params: GateParams,
    out_stem: Path,
    formats: Sequence[str] = ("png",),
    fps: float = 30.0,
    ncols: int = 1,
) -> list[Path]:
    """One panel per (label, rho, g): rho (blue, left axis), g (red, right axis) and rho's p75 (dotted) over time.

    `params` is accepted for symmetry with the other figures; the g series is drawn as given.
    """
    fmts = check_formats(formats)
    if not episodes:
        raise ValueError("episode_panels needs at least one episode")
    if len(episodes) > MAX_PANELS:
        raise ValueError(f"{len(episodes)} episode panels requested; at most {MAX_PANELS} (sample the episodes)")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    series: list[tuple[str, npt.NDArray[np.float64], npt.NDArray[np.float64]]] = []
    for label, rho, g in episodes:
        r: npt.NDArray[np.float64] = np.asarray(rho, dtype=np.float64).reshape(-1)
        gg: npt.NDArray[np.float64] = np.asarray(g, dtype=np.float64).reshape(-1)
        if r.shape != gg.shape:
            raise ValueError(f"episode {label!r}: rho has {r.size} frames but g has {gg.size}")
        series.append((str(label), r, gg))
    n = len(series)
    ncols = max(1, min(int(ncols), n))
    nrows = -(-n // ncols)
    with styled():
        from matplotlib.lines import Line2D

        fig = new_figure(7.0 if ncols == 1 else 3.6 * ncols, 0.45 + 1.5 * nrows)
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for i, ax in enumerate(axes.flat):
            if i >= n:
                ax.set_axis_off()
                continue
            label, r, gg = series[i]
            row, col = divmod(i, ncols)
            t = np.arange(r.size) / fps
            ax.plot(t, r * SCALE, color=RHO_COLOR, lw=0.9)
            body = r[1:][np.isfinite(r[1:])]  # rho_0 = 0 by definition: leave it out of the percentile
            rmax = float(body.max()) if body.size else 0.0
            if body.size:
                ax.axhline(float(np.quantile(body, 0.75)) * SCALE, color=RHO_COLOR, ls=":", lw=1.1)
            ax.set_ylim(0, max(rmax * 1.08, 1e-6) * SCALE)
            ax.set_xlim(0, max(t[-1], 1.0 / fps) if t.size else 1.0)
            ax.tick_params(axis="y", colors=RHO_COLOR)
            ax.set_title(label, loc="left")
            ax2 = ax.twinx()
            ax2.plot(t, gg, color=GATE_COLOR, lw=0.9)
            ax2.set_ylim(0, 1.05)
            ax2.set_yticks([0, 0.5, 1.0])
            ax2.grid(False)
            ax2.spines["right"].set_visible(True)
            ax2.tick_params(axis="y", colors=GATE_COLOR)
            if col == 0:
                ax.set_ylabel(r"$\rho_t$ [$\times 10^{-3}$]", color=RHO_COLOR)
            if col == ncols - 1 or i == n - 1:
                ax2.set_ylabel(r"$g_t$", color=GATE_COLOR)
            if row == nrows - 1 or i + ncols >= n:
                ax.set_xlabel("time [s]")
        handles = [
            Line2D([], [], color=RHO_COLOR, lw=1.2, label=r"$\rho_t$ (left)"),
            Line2D([], [], color=GATE_COLOR, lw=1.2, label=r"$g_t$ (right)"),
            Line2D([], [], color=RHO_COLOR, ls=":", lw=1.2, label=r"episode p75 of $\rho_t$"),
        ]
        fig.legend(handles=handles, loc="outside upper center", ncols=3, frameon=False)
        return save_figure(fig, out_stem, fmts)
