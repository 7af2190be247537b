"""`tactool validate DATASET`: every problem of a dataset at once, against lerobot and tactool's contract."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from tactool.cli.common import (
    EPISODES_HELP,
    JsonOpt,
    RepoIdOpt,
    RootOpt,
    console,
    dataset_arg,
    index_list,
    print_json,
    progress_bar,
    usage_error,
)

POLICIES = ("act", "diffusion", "smolvla", "pi0")  # tactool.validate.POLICIES, without importing it for --help


def validate(
    dataset: Path | None = typer.Argument(
        None, show_default=False, help="LeRobot v3.0 dataset folder. Or give --repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    episodes: str | None = typer.Option(None, "--episodes", "-e", help=f"{EPISODES_HELP}: only these "
                                        "(meta/stats.json and the dataset totals are then not checked)."),
    no_videos: bool = typer.Option(False, "--no-videos", help="Do not open the stored frames (videos, images) "
                                   "nor read the video streams' metadata."),
    no_gate: bool = typer.Option(False, "--no-gate", help="Do not recompute the gate from lossless tactile frames."),
    strict: bool = typer.Option(False, "--strict", help="Warnings count as errors (exit code 1)."),
    for_training: list[str] = typer.Option([], "--for-training", metavar="POLICY", help="Also report what "
                                           "lerobot-train (lerobot 0.6.1) will refuse for this policy with its "
                                           f"default config: {', '.join(POLICIES)}; repeatable or comma-separated."),
    as_json: JsonOpt = False,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar; print only the problems."),
) -> None:
    """Check a dataset against lerobot's loader and tactool's contract, reporting every problem at once.

    Checks: lerobot loads it; tactool's feature profile; rows and timestamps on the grid; video frame
    counts, and info.json's video metadata (codec, pixel format, size, frame rate, keyframe interval video.g)
    against each mp4 stream; NaN/inf; stats against the data; the gate (recomputed where the tactile frames are
    lossless); the manifest and per-episode metadata against tactool/schemas/. Problems are grouped by check,
    followed by the checks that did not apply and why (a dataset tactool did not write gets the LeRobot checks).

    --for-training POLICY runs, before a GPU hour is spent, lerobot's own config checks of that policy on the
    dataset's features (e.g. Diffusion wants every view at one size) and what its model needs (observation.state,
    an image, a task; pi0 and SmolVLA take at most 32 state and action dimensions), each problem under
    training.POLICY with the fix tactool offers.

    Exit code 1 on any error (with --strict, on any warning too), 0 otherwise.

    Examples:

      tactool validate ds

      tactool validate ds --episodes 0,3 --no-videos

      tactool validate ds --for-training diffusion,pi0 --no-videos --no-gate

      tactool validate ds --json | jq '.problems[] | select(.level == "error") | .message'
    """
    dataset = dataset_arg(dataset, repo_id, root)
    from tactool.validate import validate as validate_dataset

    wanted = index_list(episodes)
    policies = list(dict.fromkeys(p.strip().lower() for text in for_training for p in text.split(",") if p.strip()))
    if unknown := [p for p in policies if p not in POLICIES]:
        raise usage_error(f"{', '.join(unknown)}: give one of {', '.join(POLICIES)}", "--for-training")
    with progress_bar(quiet or as_json) as bar:
        tasks: dict[str, Any] = {}

        def progress(check: str, done: int, total: int) -> None:
            if check not in tasks:
                tasks[check] = bar.add_task(f"validate: {check}", total=total)
            bar.update(tasks[check], completed=done, total=total)

        report = validate_dataset(dataset, episodes=wanted, gate=not no_gate, videos=not no_videos,
                                  progress=progress, for_training=policies)
    failed = not report.ok(strict)
    if as_json:
        print_json({**report.to_dict(), "strict": strict, "for_training": policies, "ok": not failed})
    else:
        _show(report, quiet, failed)
    if failed:
        raise typer.Exit(1)


def _show(report: Any, quiet: bool, failed: bool) -> None:
    from tactool.validate import CHECKS

    head = (f"{escape(str(report.root))}: {len(report.episodes)} episode(s), {report.frames} frames"
            f"{'' if report.tactool else ' (not written by tactool)'}")
    if report.problems:
        order = {c: i for i, c in enumerate(CHECKS)}
        table = Table("check", "level", "problem", title=head, title_justify="left", show_lines=False)
        last = None
        for p in sorted(report.problems, key=lambda p: (order.get(p.check, len(order)), p.level != "error")):
            if last is not None and p.check != last:
                table.add_section()
            colour = "red" if p.level == "error" else "yellow"
            table.add_row(p.check if p.check != last else "", f"[{colour}]{p.level}[/{colour}]", escape(p.message))
            last = p.check
        console.print(table)
    elif not quiet:
        console.print(head)
    if not quiet and report.skipped:
        console.print("skipped:")
        for s in report.skipped:
            console.print(f"  {s.check}: {escape(s.reason)}")
    if report.problems or not quiet:
        verdict = "[red]FAILED[/red]" if failed else "[green]ok[/green]"
        console.print(f"{verdict}: {len(report.errors)} error(s), {len(report.warnings)} warning(s); checked "
                      f"{', '.join(report.checked)} in {report.seconds:.1f} s")
