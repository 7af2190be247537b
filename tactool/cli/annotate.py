"""`tactool curate annotate`: the contact phases as lerobot language annotations (tactool/curate/annotate.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from tactool.cli.common import (
    InPlaceOpt,
    JsonOpt,
    NewDatasetOpt,
    OverwriteOpt,
    QuietOpt,
    console,
    err_console,
    out_or_in_place,
    print_json,
    progress_bar,
)

DatasetArg = Annotated[Path, typer.Argument(help="tactool LeRobot v3.0 dataset folder.")]


def annotate(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Write the contact phases as lerobot language annotations: one "subtask" row per phase segment
    (approach, contact, release) in the language_persistent column, timed by the segment's first frame.

    lerobot reads them back with LeRobotDataset(...)[i]["language_persistent"] and
    lerobot.datasets.language_render.active_at(t, persistent=rows, style="subtask"). Videos are hardlinked.

    Examples:

      tactool curate annotate ds --out ds-annotated

      tactool curate annotate ds --in-place --json
    """
    from tactool.curate.annotate import annotate_dataset

    out_or_in_place(out, in_place)
    # a bar left on a log file (or before an error line) says nothing: only on a terminal
    with progress_bar(quiet or as_json or not err_console.is_terminal) as bar:
        task = bar.add_task(f"annotate {dataset.name}", total=None)
        res = annotate_dataset(dataset, out, in_place=in_place, overwrite=overwrite,
                               progress=lambda stage: bar.update(task, description=f"annotate {dataset.name}: {stage}"))
    episodes: list[dict[str, Any]] = [
        {"episode": e, "subtasks": [{"content": s.content, "timestamp": s.timestamp, "frame": s.frame} for s in items]}
        for e, items in sorted(res.episodes.items())]
    if as_json:
        print_json({"source": str(res.source), "out": str(res.out),
                    "backup": None if res.backup is None else str(res.backup), "column": "language_persistent",
                    "style": "subtask", "phases": res.phases, "rows": res.rows, "episodes": episodes})
        return
    if quiet:
        return
    table = Table("episode", "subtasks (phase from t s)")
    for r in episodes:
        segments = ", ".join(f"{s['content']} {s['timestamp']:.2f}" for s in r["subtasks"])
        table.add_row(str(r["episode"]), escape(segments))
    console.print(table)
    console.print(f"wrote {escape(str(res.out))}: {res.rows} subtask row(s) in language_persistent, from the "
                  f"{res.phases} phases")
    if res.backup is not None:
        console.print(f"the original is kept at {escape(str(res.backup))}")
