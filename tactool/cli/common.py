"""What the commands share: the options they all take, usage errors, --json output, progress bars."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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
EPISODES_HELP = "Episodes: 0,3,5-9 (5-9 inclusive; 2:5 is 2 to 4)"
EpisodesOpt = Annotated[str | None, typer.Option("--episodes", "-e", help=f"{EPISODES_HELP}; default: all.")]
RepoIdOpt = Annotated[str | None, typer.Option("--repo-id", help="The dataset by its repo id USER/NAME: the folder "
                                               "$HF_LEROBOT_HOME/USER/NAME, as lerobot resolves it (or --root).")]
RootOpt = Annotated[Path | None, typer.Option("--root", help="With --repo-id: the dataset's folder (lerobot's "
                                              "--dataset.root).")]
DatasetArg = Annotated[Path | None, typer.Argument(help="The dataset folder (or give --repo-id).",
                                                   show_default=False)]
MappingOpt = Annotated[Path | None, typer.Option("--mapping", "-m", help="Topic -> role mapping file (YAML/JSON) "
                                                                        "for reading logs.")]


def usage_error(message: str, *options: str) -> typer.BadParameter:
    """A malformed or contradictory command line: typer prints the usage and exits 2 (bad data exits 1)."""
    return typer.BadParameter(message, param_hint=list(options) or None)


def out_or_in_place(out: Path | None, in_place: bool) -> None:
    if (out is None) == (not in_place):
        raise usage_error("give --out NEW_DATASET or --in-place (not both)", "--out", "--in-place")


def index_list(text: str | None, option: str = "--episodes") -> list[int] | None:
    """The one episode syntax ("0,3,5-9") -> [0, 3, 5, 6, 7, 8, 9]; None -> None (all)."""
    from tactool.core.selection import parse_episodes

    if text is None:
        return None
    try:
        return parse_episodes(text)
    except ValueError as err:
        raise usage_error(f"{text!r}: {err}", option) from err


def dataset_arg(path: Path | None, repo_id: str | None, root: Path | None) -> Path:
    """A read command's dataset from its path argument or --repo-id/--root (tactool.dataset.location)."""
    from tactool.dataset.location import resolve

    try:
        return resolve(path, repo_id, root)
    except ValueError as err:
        raise usage_error(str(err), "DATASET", "--repo-id", "--root") from err


def print_json(obj: Any) -> None:
    from tactool.files import jsonable

    sys.stdout.write(json.dumps(jsonable(obj), indent=2) + "\n")


def progress_bar(quiet: bool) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=err_console, disable=quiet, transient=False)


@contextmanager
def count_bar(quiet: bool, what: str) -> Iterator[Callable[[int, int], None]]:
    """One bar over long counted work (frames, episodes): yields its (done, total) callback."""
    with progress_bar(quiet) as bar:
        task: Any = None

        def update(done: int, total: int) -> None:
            nonlocal task
            if task is None:
                task = bar.add_task(what, total=total)
            bar.update(task, completed=done)

        yield update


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
