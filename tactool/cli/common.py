"""Console helpers shared by the commands: one error line, --json output, progress bars."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def print_json(obj: Any) -> None:
    from tactool.dataset.writer import jsonable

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
