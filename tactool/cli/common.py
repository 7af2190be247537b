"""What the commands share: the options they all take, usage errors, --json output, progress bars."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace an existing --out.")]
NewDatasetOpt = Annotated[Path | None, typer.Option(
    "--out", "-o", help="New dataset folder to write (refused if it exists, unless --overwrite).")]
InPlaceOpt = Annotated[bool, typer.Option(
    "--in-place", help="Replace DATASET, keeping the original as DATASET.backup-<time> beside it.")]
EpisodesOpt = Annotated[str | None, typer.Option("--episodes", help="Comma-separated episode indices (default: "
                                                                    "all).")]
MappingOpt = Annotated[Path | None, typer.Option("--mapping", "-m", help="Topic -> role mapping file (YAML/JSON) "
                                                                        "for reading logs.")]


def usage_error(message: str, *options: str) -> typer.BadParameter:
    """A malformed or contradictory command line: typer prints the usage and exits 2 (bad data exits 1)."""
    return typer.BadParameter(message, param_hint=list(options) or None)


def out_or_in_place(out: Path | None, in_place: bool) -> None:
    if (out is None) == (not in_place):
        raise usage_error("give --out NEW_DATASET or --in-place (not both)", "--out", "--in-place")


def index_list(text: str | None, option: str = "--episodes") -> list[int] | None:
    """"0,3,7" -> [0, 3, 7]; None -> None (all)."""
    if text is None:
        return None
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise usage_error(f"{text!r}: give episode indices separated by commas, e.g. 0,3", option) from err
    if not out or min(out) < 0:
        raise usage_error(f"{text!r}: give episode indices >= 0 separated by commas, e.g. 0,3", option)
    return out


def print_json(obj: Any) -> None:
    from tactool.files import jsonable

    sys.stdout.write(json.dumps(jsonable(obj), indent=2) + "\n")


def progress_bar(quiet: bool) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=err_console, disable=quiet, transient=False)


def preload_lerobot(quiet: bool) -> None:
    """Import lerobot (and torch) before the progress bars start, so the first bar measures conversion."""
    if quiet:
        import lerobot.datasets.lerobot_dataset
        return
    with err_console.status("loading lerobot"):
        import lerobot.datasets.lerobot_dataset  # noqa: F401


class ConvertProgress:
    """Adapter from tactool.convert's progress protocol to a rich progress bar."""

    def __init__(self, bar: Progress) -> None:
        self.bar = bar
        self.task: Any = None

    def log_started(self, path: Path, index: int, total: int, frames: int) -> None:
        self.task = self.bar.add_task(f"[{index + 1}/{total}] {path.name}", total=frames)

    def frame_done(self, done: int) -> None:
        if self.task is not None:
            self.bar.update(self.task, completed=done)

    def log_finished(self, path: Path, error: str | None) -> None:
        if error is not None:
            err_console.print(f"[red]rejected[/red] {escape(error)}")
        self.task = None


class StageBars:
    """(stage, done, total) callbacks -> one bar per stage."""

    def __init__(self, bar: Progress) -> None:
        self.bar = bar
        self.tasks: dict[str, Any] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage not in self.tasks:
            self.tasks[stage] = self.bar.add_task(stage, total=total)
        self.bar.update(self.tasks[stage], completed=done, total=total)
