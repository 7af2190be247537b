"""`tactool stats DATASET --out DIR`: gate_stats.json, dataset_stats.json, the figures and report.html."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactool.core.phases import PhaseParams
from tactool.dataset.reader import episodes_table, info, is_dataset
from tactool.errors import TactoolError
from tactool.files import finite, write_json
from tactool.stats.datasetstats import Thresholds, dataset_stats
from tactool.stats.gatestats import gate_params, gate_stats, load_episodes, sample_episodes

GATE_STATS = "gate_stats.json"
DATASET_STATS = "dataset_stats.json"
REPORT = "report.html"


@dataclass(frozen=True)
class StatsOptions:
    sample: int | None = None  # gate statistics over K random episodes (the paper: 5)
    seed: int = 0
    formats: tuple[str, ...] = ("png",)
    phases: PhaseParams | None = None  # None: the dataset's stored phases (or the defaults)
    thresholds: Thresholds = field(default_factory=Thresholds)
    panels: int = 5  # episodes drawn one panel each in episode_panels
    thumbnails: int = 8  # episodes with camera/tactile thumbnails at contact onset
    report: bool = True


def _thumbnails(root: Path, stats: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Frames of every camera and tactile view at the first contact onset of up to n episodes, spread
    evenly over the dataset; each costs one seek and a keyframe's decode per view."""
    from tactool.dataset.frames import frame_at

    if n <= 0:
        return []
    fps = float(stats["dataset"]["fps"] or 30)
    with_onset = [r for r in stats["episodes"] if r.get("first_onset_s") is not None]
    pick = [with_onset[int(i)] for i in np.unique(np.linspace(0, len(with_onset) - 1, n).round())] \
        if with_onset else []
    keys = list(stats["dataset"]["image_features"])
    eps = {int(e["episode_index"]): e for e in episodes_table(root)}
    out = []
    for r in pick:
        k = round(r["first_onset_s"] * fps)
        ep = eps[r["episode_index"]]
        out.append({"episode_index": r["episode_index"], "frame_index": k, "time_s": k / fps,
                    "images": {key: frame_at(root, key, ep, k) for key in keys}})
    return out


def write_stats(root: Path, out_dir: Path, opts: StatsOptions = StatsOptions(),
                step: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Compute and write everything; returns the summary that `--json` prints."""
    from tactool.stats import figures, report

    started = time.perf_counter()
    if not is_dataset(root):
        raise TactoolError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    if out_dir.resolve() == root.resolve() or is_dataset(out_dir):
        raise TactoolError(f"{out_dir}: is a dataset; choose another --out for the statistics")
    try:
        figures.check_formats(opts.formats)
    except ValueError as err:
        raise TactoolError(f"--format: {err}") from err
    out_dir.mkdir(parents=True, exist_ok=True)
    say = step or (lambda _msg: None)
    say("dataset statistics")
    ds = dataset_stats(root, opts.phases, opts.thresholds)
    files: dict[str, Any] = {DATASET_STATS: str(out_dir / DATASET_STATS)}
    gs = None
    figs: dict[str, Path] = {}
    if ds["tactile"]["available"]:
        say("gate statistics")
        params, source = gate_params(root)
        eps = load_episodes(root)
        gs = gate_stats(eps, params, opts.sample, opts.seed, source)
        chosen = set(gs["sample"]["episodes"])
        used = [e for e in eps if e.episode_index in chosen]
        rho = np.concatenate([e.rho[1:] for e in used])
        say("figures")
        fdir = out_dir / "figures"
        fdir.mkdir(exist_ok=True)
        written = {
            "rho_histogram": figures.rho_histogram(rho, params, fdir / "rho_histogram", opts.formats),
            "gate_curve": figures.gate_curve(rho, params, fdir / "gate_curve", opts.formats),
        }
        panel_idx = set(sample_episodes(sorted(chosen), min(opts.panels, len(chosen)), opts.seed))
        panel_eps = [(f"episode {e.episode_index} · {e.task}", e.rho, e.gate) for e in used
                     if e.episode_index in panel_idx]
        written["episode_panels"] = figures.episode_panels(panel_eps, params, fdir / "episode_panels", opts.formats,
                                                           fps=float(info(root).get("fps", 30)))
        figs = {k: next(p for p in v if p.suffix == ".png") for k, v in written.items() if
                any(p.suffix == ".png" for p in v)}
        files["figures"] = {k: [str(p) for p in v] for k, v in written.items()}
        write_json(out_dir / GATE_STATS, finite(gs))
        files[GATE_STATS] = str(out_dir / GATE_STATS)
    write_json(out_dir / DATASET_STATS, finite(ds))
    if opts.report:
        say("report")
        thumbs = _thumbnails(root, ds, opts.thumbnails)
        report.render_report(finite(ds), finite(gs), figs, thumbs, out_dir / REPORT)
        files[REPORT] = str(out_dir / REPORT)
    summary: dict[str, Any] = {
        "dataset": str(root), "out": str(out_dir), "episodes": ds["dataset"]["episodes"],
        "frames": ds["dataset"]["frames"], "warnings": len(ds["warnings"]),
        "warning_kinds": sorted({w["kind"] for w in ds["warnings"]}), "files": files,
        "seconds": round(time.perf_counter() - started, 3),
    }
    if gs is not None:
        summary["gate"] = {"rho": gs["rho"], **gs["gate"], "params": gs["params"], "sample": gs["sample"]}
        summary["tactile"] = ds["tactile"]
    return finite(summary)
