"""`tactool stats DATASET --out DIR`: gate statistics, dataset statistics, figures and the HTML report."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from tactool.cli.common import (
    JsonOpt,
    QuietOpt,
    RepoIdOpt,
    RootOpt,
    console,
    dataset_arg,
    err_console,
    print_json,
    usage_error,
)


def stats(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="LeRobot v3.0 dataset folder. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    out: Path = typer.Option(..., "--out", "-o", help="Folder for gate_stats.json, dataset_stats.json, "
                             "figures/ and report.html (created; files in it are replaced)."),
    sample: int | None = typer.Option(None, "--sample", min=1, help="Gate statistics over K random episodes "
                                      "(the paper uses 5); default: all."),
    seed: int = typer.Option(0, "--seed", help="Seed of the episode sample."),
    formats: str = typer.Option("png", "--format", help="Figure formats, comma-separated: png, svg, pdf."),
    phase_on: float | None = typer.Option(None, "--phase-on", help="Gate value that starts contact [0.75]."),
    phase_off: float | None = typer.Option(None, "--phase-off", help="Gate value below which contact ends [0.5]."),
    min_gap_s: float | None = typer.Option(None, "--min-gap-s", help="Bridge contact dips shorter than this [0.3]."),
    min_contact_s: float | None = typer.Option(None, "--min-contact-s", help="Drop shorter contacts [0.2]."),
    min_seconds: float = typer.Option(2.0, "--min-seconds", help="Warn about episodes shorter than this."),
    panels: int = typer.Option(5, "--panels", min=1, max=50, help="Episodes drawn in episode_panels."),
    thumbnails: int = typer.Option(8, "--thumbnails", min=0, help="Episodes with thumbnails at contact onset."),
    no_report: bool = typer.Option(False, "--no-report", help="Only the JSON files and figures."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Gate statistics (the paper's), dataset statistics and a one-page HTML report.

    Contact phases (approach / contact / release) come from the dataset's meta/tactool/phases.parquet, or
    are computed from the gate with the --phase-* thresholds.

    Examples:

      tactool stats ds --out ds-report

      tactool stats ds --out fig --sample 5 --seed 0 --format png,pdf

      tactool stats ds --out r --json | jq .gate.rho
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from dataclasses import replace

    from tactool.core.phases import PhaseParams
    from tactool.plotting import check_formats
    from tactool.stats.datasetstats import Thresholds
    from tactool.stats.run import StatsOptions, write_stats

    chosen = tuple(f.strip() for f in formats.split(",") if f.strip())
    try:
        check_formats(chosen)
    except ValueError as err:
        raise usage_error(str(err), "--format") from err
    given = {k: v for k, v in (("on", phase_on), ("off", phase_off), ("min_gap_s", min_gap_s),
                               ("min_contact_s", min_contact_s)) if v is not None}
    try:
        phases = replace(PhaseParams(), **given) if given else None
    except ValueError as err:
        raise usage_error(str(err)) from err
    opts = StatsOptions(sample=sample, seed=seed, formats=chosen,
                        phases=phases, thresholds=Thresholds(min_seconds=min_seconds), panels=panels,
                        thumbnails=thumbnails, report=not no_report)
    show = not (quiet or as_json)
    with err_console.status("stats") as status:
        summary = write_stats(dataset, out, opts, (lambda m: status.update(m)) if show else None)
    if as_json:
        print_json(summary)
        return
    if quiet:
        return
    console.print(f"{escape(str(dataset))}: {summary['episodes']} episodes, {summary['frames']} frames -> "
                  f"{escape(str(out))} in {summary['seconds']:.1f} s")
    g = summary.get("gate")
    if g:
        r = g["rho"]
        console.print(f"  rho (t >= 1, {r['count']} steps): median {r['median']:.3e}  p90 {r['p90']:.3e}  "
                      f"mean {r['mean']:.3e}  std {r['std']:.3e}  cv {r['cv']:.2f}")
        console.print(f"  gate: span {g['span_mean']:.2f} of \\[g_min, g_max], time average "
                      f"{g['time_mean_min']:.2f}-{g['time_mean_max']:.2f}")
    if summary["warnings"]:
        console.print(f"  [yellow]{summary['warnings']} warning(s)[/yellow]: {', '.join(summary['warning_kinds'])}")
    for name in ("report.html", "gate_stats.json", "dataset_stats.json"):
        if name in summary["files"]:
            console.print(f"  {escape(str(summary['files'][name]))}")
