"""`tactool curate`: filter, trim, split, merge and label datasets, resize their views and extend their state;
each writes a new dataset (or replaces the input with --in-place, keeping a backup) and records itself in the
manifest's provenance."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from tactool.choices import ImageFit
from tactool.cli.annotate import annotate as annotate_cmd
from tactool.cli.common import (
    EPISODES_HELP,
    InPlaceOpt,
    JsonOpt,
    NewDatasetOpt,
    OverwriteOpt,
    QuietOpt,
    console,
    count_bar,
    err_console,
    out_or_in_place,
    preload_lerobot,
    print_json,
    progress_bar,
    usage_error,
)

app = typer.Typer(no_args_is_help=True, add_completion=False, help=(
    "Curate datasets: each command writes a new dataset (--out) or replaces its input (--in-place, keeping a "
    "backup), and records what it did in meta/tactool/manifest.json's provenance.\n\n"
    "  tactool curate filter DS --out NEW --min-seconds 2 --contact\n\n"
    "  tactool curate trim DS --out NEW\n\n"
    "  tactool curate split DS --in-place --val 0.1 --test 0.1\n\n"
    "  tactool curate merge A B C --out M\n\n"
    "  tactool curate label DS --in-place --episode 3 --failure\n\n"
    "  tactool curate resize DS --out NEW --size 224x224 --state-with gate,rho\n\n"
    "  tactool curate state DS --in-place --with gate,rho\n\n"
    "  tactool curate annotate DS --out NEW"))

DatasetArg = Annotated[Path, typer.Argument(help="tactool LeRobot v3.0 dataset folder.")]


def _target(out: Path | None, in_place: bool, dry_run: bool = False) -> None:
    if not dry_run:
        out_or_in_place(out, in_place)


@contextmanager
def _progress(quiet: bool, what: str) -> Iterator[Any]:
    # a bar left on a log file (or before an error line) says nothing: only on a terminal
    with progress_bar(quiet or not err_console.is_terminal) as bar:
        task = bar.add_task(what, total=None)
        yield lambda stage: bar.update(task, description=f"{what}: {stage}")


def _written(res: Any) -> dict[str, Any]:
    v = res.videos
    return {"out": str(res.out), "backup": None if res.backup is None else str(res.backup),
            "episodes": res.episodes, "frames": res.frames, "episode_map": res.episode_map, "splits": res.splits,
            "videos": {"files": v.files, "hardlinked": v.linked, "copied": v.copied, "reencoded": v.reencoded,
                       "dropped_files": v.dropped_files, "dead_seconds": round(v.dead_seconds, 3)},
            "notes": res.notes}


def _report(res: Any) -> None:
    v = res.videos
    console.print(f"wrote {escape(str(res.out))}: {res.episodes} episode(s), {res.frames} frames")
    if res.backup is not None:
        console.print(f"the original is kept at {escape(str(res.backup))}")
    if v.reencoded:
        console.print(f"[yellow]re-encoded[/yellow] {len(v.reencoded)} video file(s) with the dataset's encoder "
                      "settings: lossy, a second generation of compression")
    elif v.files:
        console.print(f"videos: {v.files} file(s) kept as they are ({v.linked} hardlinked, {v.copied} copied), "
                      "none re-encoded")
    if v.dead_seconds > 0:
        console.print(f"  {v.dead_seconds:.2f} s of dropped frames (per camera) stay in them as unused bytes; "
                      "--compact re-encodes the files without them")
    for note in res.notes:
        err_console.print(f"[yellow]note:[/yellow] {escape(note)}")


@app.command("filter")
def filter_cmd(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    min_frames: int | None = typer.Option(None, "--min-frames", min=1, help="Drop episodes shorter than N frames."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Drop episodes longer than N frames."),
    min_seconds: float | None = typer.Option(None, "--min-seconds", help="Drop episodes shorter than this."),
    max_seconds: float | None = typer.Option(None, "--max-seconds", help="Drop episodes longer than this."),
    min_sync_quality: float | None = typer.Option(None, "--min-sync-quality", min=0.0, max=1.0, help=(
        "Drop episodes where fewer than this share of frames had every image stream within the sync tolerance.")),
    require: list[str] = typer.Option([], "--require", help="Drop episodes whose log lacked this stream role "
                                      "(e.g. spacemouse_twist, tactile_left); repeatable."),
    contact: bool | None = typer.Option(None, "--contact/--no-contact", help="Keep only episodes with (without) "
                                        "contact: any gate at or above the phase threshold."),
    success: bool = typer.Option(False, "--success", help="Keep episodes labelled successful (combine freely)."),
    failure: bool = typer.Option(False, "--failure", help="Keep episodes labelled failed."),
    unlabeled: bool = typer.Option(False, "--unlabeled", help="Keep episodes without a success label."),
    task: list[str] = typer.Option([], "--task", help="Keep episodes of this task; repeatable."),
    episodes: str | None = typer.Option(None, "--episodes", "-e", help=f"Keep only these. {EPISODES_HELP}."),
    drop: str | None = typer.Option(None, "--drop", help="Drop these episodes (the same syntax as --episodes)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Show what would be kept and dropped; write nothing."),
    compact: bool = typer.Option(False, "--compact", help="Re-encode video files so dropped episodes leave no "
                                 "unused bytes (lossy; by default videos are kept as they are)."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Keep the episodes that pass every criterion; the table says why each other one goes.

    Videos are not re-encoded: kept episodes keep pointing into the same files.

    Examples:

      tactool curate filter ds --dry-run --min-seconds 3 --min-sync-quality 0.95

      tactool curate filter ds --out ds-good --success --contact --require spacemouse_twist

      tactool curate filter ds --in-place --drop 4,17
    """
    from tactool.curate.filter import Criteria, filter_dataset

    _target(out, in_place, dry_run)
    c = Criteria(min_frames=min_frames, max_frames=max_frames, min_seconds=min_seconds, max_seconds=max_seconds,
                 min_sync_quality=min_sync_quality, require=tuple(require), contact=contact,
                 success=tuple(n for n, on in (("success", success), ("failure", failure),
                                               ("unlabeled", unlabeled)) if on),
                 tasks=tuple(task), episodes=episodes, drop=drop)
    with _progress(quiet or as_json or dry_run, f"filter {dataset.name}") as say:
        res = filter_dataset(dataset, out, c, dry_run=dry_run, in_place=in_place, overwrite=overwrite,
                             compact=compact, progress=say)
    rows: list[dict[str, Any]] = [
        {"episode": r.episode, "keep": r.keep, "task": r.task, "frames": r.frames, "seconds": round(r.seconds, 3),
         "sync_quality": r.sync_quality, "contact_frames": r.contact_frames, "success": r.success,
         "reasons": r.reasons} for r in res.rows]
    if as_json:
        print_json({"source": str(res.source), "dry_run": dry_run, "criteria": c.to_args(), "kept": res.kept,
                    "dropped": [r["episode"] for r in rows if not r["keep"]], "episodes": rows,
                    "written": None if res.written is None else _written(res.written)})
        return
    if not quiet or dry_run:
        table = Table("ep", "", "frames", "sec", "sync", "touch", "label", "task", "why")
        table.columns[7].max_width = 20
        table.columns[7].no_wrap = True
        for r in rows:
            sync = "-" if r["sync_quality"] is None else f"{r['sync_quality']:.3f}"
            table.add_row(str(r["episode"]), "[green]keep[/green]" if r["keep"] else "[red]drop[/red]",
                          str(r["frames"]), f"{r['seconds']:.1f}", sync,
                          "-" if r["contact_frames"] is None else str(r["contact_frames"]),
                          {True: "yes", False: "no", None: "-"}[r["success"]], escape(str(r["task"])),
                          escape("; ".join(r["reasons"])))
        console.print(table)
    console.print(f"{len(res.kept)} of {len(rows)} episode(s) kept"
                  + (" (dry run: nothing written)" if dry_run else ""))
    if res.written is not None and not quiet:
        _report(res.written)


@app.command("trim")
def trim_cmd(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    idle_seconds: float = typer.Option(1.0, "--idle-seconds", help="Cut idle heads/tails longer than this."),
    margin_seconds: float = typer.Option(0.2, "--margin-seconds", help="Idle time kept next to the motion."),
    motion_threshold: float = typer.Option(0.05, "--motion-threshold", help="SpaceMouse deflection (of full "
                                           "scale) that counts as commanded motion."),
    action_threshold: float = typer.Option(1e-4, "--action-threshold", help="Change of any action dimension "
                                           "between frames that counts as commanded motion (m, rad, gripper)."),
    episodes: str | None = typer.Option(None, "--episodes", "-e", help=f"Trim only these. {EPISODES_HELP}."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Show what would be cut; write nothing."),
    compact: bool = typer.Option(False, "--compact", help="Re-encode video files without the cut frames "
                                 "(lossy; by default videos are kept and only the episodes' spans move)."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Cut idle heads and tails: spans with no commanded motion and no contact longer than --idle-seconds.

    Commanded motion is a SpaceMouse axis beyond --motion-threshold, a SpaceMouse button, or the action
    changing by more than --action-threshold; contact is the gate at or above the phase threshold. Videos are
    not re-encoded (unless --compact): the episodes' spans in the files move.

    Examples:

      tactool curate trim ds --dry-run

      tactool curate trim ds --out ds-trimmed --idle-seconds 0.5 --margin-seconds 0.1
    """
    from tactool.curate.trim import TrimOptions, trim_dataset

    _target(out, in_place, dry_run)
    opts = TrimOptions(idle_seconds=idle_seconds, margin_seconds=margin_seconds,
                       spacemouse_threshold=motion_threshold, action_threshold=action_threshold, episodes=episodes)
    with _progress(quiet or as_json or dry_run, f"trim {dataset.name}") as say:
        res = trim_dataset(dataset, out, opts, dry_run=dry_run, in_place=in_place, overwrite=overwrite,
                           compact=compact, progress=say)
    rows: list[dict[str, Any]] = [
        {"episode": c.episode, "frames": c.frames, "head": c.head, "tail": c.tail, "kept": c.kept,
         "idle_head": c.idle_head, "idle_tail": c.idle_tail, "note": c.note} for c in res.cuts]
    if as_json:
        print_json({"source": str(res.source), "dry_run": dry_run, "episodes": rows,
                    "written": None if res.written is None else _written(res.written)})
        return
    cut = [r for r in rows if r["head"] or r["tail"]]
    if not quiet or dry_run:
        table = Table("episode", "frames", "cut head", "cut tail", "kept", "note")
        for r in rows:
            if r["head"] or r["tail"] or r["note"]:
                table.add_row(str(r["episode"]), str(r["frames"]), str(r["head"]), str(r["tail"]), str(r["kept"]),
                              escape(r["note"]))
        if table.row_count:
            console.print(table)
    frames = sum(r["head"] + r["tail"] for r in rows)
    console.print(f"{len(cut)} of {len(rows)} episode(s) trimmed, {frames} frames cut"
                  + (" (dry run: nothing written)" if dry_run else ""))
    if res.written is not None and not quiet:
        _report(res.written)


@app.command("split")
def split_cmd(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    val: float = typer.Option(0.1, "--val", min=0.0, max=0.99, help="Share of episodes for validation."),
    test: float = typer.Option(0.0, "--test", min=0.0, max=0.99, help="Share of episodes for test."),
    seed: int = typer.Option(0, "--seed", help="Seed of the draw."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Show the split; write nothing."),
    as_json: JsonOpt = False,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No output but errors."),
) -> None:
    """Split episodes into train / val (/ test), stratified by task, into info.json's "splits".

    Each split is written as episode ranges ("0:3,5:9"); `tactool train --split` and `tactool eval` read them.

    Examples:

      tactool curate split ds --in-place --val 0.1 --test 0.1 --seed 0

      tactool curate split ds --dry-run --val 0.2
    """
    from tactool.curate.split import split_dataset
    from tactool.dataset.layout import encode_split

    _target(out, in_place, dry_run)
    res = split_dataset(dataset, out, val=val, test=test, seed=seed, dry_run=dry_run, in_place=in_place,
                        overwrite=overwrite)
    enc = {k: encode_split(v) for k, v in res.splits.items() if v}
    if as_json:
        print_json({"source": str(res.source), "dry_run": dry_run, "splits": res.splits, "encoded": enc,
                    "written": None if res.written is None else _written(res.written)})
        return
    if quiet:
        return
    table = Table("split", "episodes", "tasks", "in info.json")
    n_tasks = len(set(res.tasks.values()))
    for name, eps in res.splits.items():
        table.add_row(name, str(len(eps)), f"{len({res.tasks[e] for e in eps})} of {n_tasks}", enc.get(name, "-"))
    console.print(table)
    if dry_run:
        console.print("dry run: nothing written")
    elif res.written is not None:
        _report(res.written)


@app.command("merge")
def merge_cmd(
    datasets: Annotated[list[Path], typer.Argument(help="Two or more tactool datasets with the same features.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="New dataset folder to write (refused if it exists, "
                                      "unless --overwrite).")],
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Merge datasets into one: episodes in the order given, tasks united, splits and provenance kept.

    The datasets must have the same features (dtype, shape, names) and gate settings. Videos are joined
    without re-encoding.

    Examples:

      tactool curate merge day1 day2 day3 --out week
    """
    from tactool.curate.merge import merge_datasets

    with _progress(quiet or as_json, f"merge {len(datasets)} datasets") as say:
        res = merge_datasets(datasets, out, overwrite=overwrite, progress=say)
    summary = {"out": str(res.out), "inputs": [str(p) for p in res.inputs], "offsets": res.offsets,
               "episodes": res.episodes, "frames": res.frames, "tasks": res.tasks, "splits": res.splits}
    if as_json:
        print_json(summary)
        return
    if quiet:
        return
    for p, o in zip(res.inputs, res.offsets, strict=True):
        console.print(f"  {escape(str(p))}: episodes from {o}")
    console.print(f"wrote {escape(str(res.out))}: {res.episodes} episode(s), {res.frames} frames, "
                  f"{len(res.tasks)} task(s); videos joined without re-encoding")


@app.command("label")
def label_cmd(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    episode: str | None = typer.Option(None, "--episodes", "-e", "--episode", help=f"The episodes to label. "
                                       f"{EPISODES_HELP}."),
    success: bool = typer.Option(False, "--success", help="Label them successful."),
    failure: bool = typer.Option(False, "--failure", help="Label them failed."),
    unlabeled: bool = typer.Option(False, "--unlabeled", help="Remove their success label."),
    task: str | None = typer.Option(None, "--task", help="Set their task (the language instruction)."),
    note: str | None = typer.Option(None, "--note", help="Add a note to them."),
    csv_file: Path | None = typer.Option(None, "--csv", help="CSV with columns episode,success,task,notes "
                                         "(empty cells change nothing; success: true/false/unlabeled)."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Set success labels, tasks or notes per episode, from the command line or a CSV.

    A changed task updates lerobot's meta/tasks.parquet and every task_index with it.

    Examples:

      tactool curate label ds --in-place --episodes 3 --failure --note "dropped the tile"

      tactool curate label ds --out ds2 --episodes 0-9 --task "peel the cucumber"

      tactool curate label ds --in-place --csv labels.csv
    """
    from tactool.curate.label import Change, label_dataset, read_csv
    from tactool.curate.source import load, parse_episodes

    _target(out, in_place)
    flags = [n for n, on in (("success", success), ("failure", failure), ("unlabeled", unlabeled)) if on]
    if len(flags) > 1:
        raise usage_error("give one of them", "--success", "--failure", "--unlabeled")
    if episode is None and (flags or task is not None or note is not None):
        raise usage_error("--success/--failure/--unlabeled, --task and --note need --episodes", "--episodes")
    changes = read_csv(csv_file) if csv_file is not None else []
    if episode is not None:
        eps = parse_episodes(episode, load(dataset).n, dataset, "--episodes")
        changes += [Change(e, flags[0] if flags else None, task, note) for e in eps]
    with _progress(quiet or as_json, f"label {dataset.name}") as say:
        res = label_dataset(dataset, out, changes, in_place=in_place, overwrite=overwrite, progress=say)
    rows: list[dict[str, Any]] = [
        {"episode": r.episode, "success": r.success, "task": r.task, "notes": r.notes, "changed": r.changed}
        for r in res.rows]
    if as_json:
        print_json({"source": str(res.source), "episodes": rows, "written": _written(res.written)})
        return
    if quiet:
        return
    table = Table("episode", "success", "task", "notes", "changed")
    for r in rows:
        table.add_row(str(r["episode"]), {True: "yes", False: "no", None: "-"}[r["success"]], escape(r["task"][:40]),
                      escape("; ".join(r["notes"])[:60]), ", ".join(r["changed"]))
    console.print(table)
    _report(res.written)


StateWithText = "comma-separated: gate, rho, wrench, effort (names contact_gate, contact_rho, wrench_*, effort_*)"


@app.command("resize")
def resize_cmd(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    size: str = typer.Option(..., "--size", metavar="HxW", help="Store every camera and tactile view at HEIGHTx"
                             "WIDTH, e.g. 224x224."),
    fit: ImageFit = typer.Option("pad", "--fit", help="pad (aspect ratio kept, black borders) or crop (aspect "
                                 "ratio kept, centre cut)."),
    state_with: str | None = typer.Option(None, "--state-with", metavar="LIST", help="Also append to "
                                          f"observation.state, {StateWithText}."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Store every camera and tactile view at one size (stock policies such as Diffusion need one).

    Diffusion Policy refuses image features of different shapes. The dataset is rebuilt through lerobot's
    writer with its own video encoder settings: the videos are re-encoded (lossy, a second generation of
    compression); images stored as PNG stay lossless. Every other column is copied bit for bit. The gate
    columns are kept: they were computed from the raw frames at ingest, and the manifest's "images" section
    says so.

    Examples:

      tactool curate resize ds --out ds-224 --size 224x224

      tactool curate resize ds --out ds-dp --size 96x96 --fit crop --state-with gate,rho
    """
    from tactool.core.imaging import parse_size
    from tactool.core.state_with import parse_state_with
    from tactool.curate.resize import resize_dataset

    _target(out, in_place)
    try:
        hw = parse_size(size, "--size")
    except ValueError as err:
        raise usage_error(str(err), "--size") from err
    try:
        items = parse_state_with(state_with)
    except ValueError as err:
        raise usage_error(str(err), "--state-with") from err
    silent = quiet or as_json
    preload_lerobot(silent)
    with count_bar(silent or not err_console.is_terminal, f"resize {dataset.name}") as update:
        res = resize_dataset(dataset, out, hw, fit, state_with=items, in_place=in_place, overwrite=overwrite,
                             progress=update)
    summary = {"source": str(dataset), "out": str(res.out), "backup": None if res.backup is None else str(res.backup),
               "episodes": res.episodes, "frames": res.frames, "size": list(res.size), "fit": res.fit,
               "resized": res.resized, "state_with": res.state_with, "state_added": res.state_added,
               "state_names": res.state_names,
               "seconds": round(res.seconds, 3), "notes": res.notes}
    if as_json:
        print_json(summary)
        return
    if quiet:
        return
    h, w = res.size
    console.print(f"wrote {escape(str(res.out))}: {res.episodes} episode(s), {res.frames} frames; "
                  f"{len(res.resized)} view(s) stored at {h}x{w} ({res.fit}) in {res.seconds:.1f} s")
    console.print("[yellow]re-encoded[/yellow] the videos with the dataset's encoder settings: lossy, a second "
                  "generation of compression; the gate columns are kept (computed from the raw frames at ingest)")
    if res.state_names is not None:
        console.print(f"observation.state: {len(res.state_names)} values (+ {escape(', '.join(res.state_added))})")
    if res.backup is not None:
        console.print(f"the original is kept at {escape(str(res.backup))}")
    for note in res.notes:
        err_console.print(f"[yellow]note:[/yellow] {escape(note)}")


@app.command("state")
def state_cmd(
    dataset: DatasetArg,
    out: NewDatasetOpt = None,
    in_place: InPlaceOpt = False,
    overwrite: OverwriteOpt = False,
    with_: str = typer.Option(..., "--with", "--state-with", metavar="LIST", help=f"Append to observation.state, "
                              f"{StateWithText}."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Append contact (and force) values to observation.state, where stock lerobot policies look.

    ACT, Diffusion, SmolVLA and pi0 read the state vector only; this is how they see contact. Only the state
    column is rewritten (its stats recomputed); videos and images are hardlinked, nothing is re-encoded. The
    manifest records the items in "state_with" and the new "state_names".

    Examples:

      tactool curate state ds --out ds-contact --with gate,rho

      tactool curate state ds --in-place --with gate,rho,wrench
    """
    from tactool.core.state_with import parse_state_with
    from tactool.curate.state import state_dataset

    _target(out, in_place)
    try:
        items = parse_state_with(with_)
    except ValueError as err:
        raise usage_error(str(err), "--with") from err
    if not items:
        raise usage_error("name at least one of gate, rho, wrench, effort", "--with")
    with _progress(quiet or as_json, f"state {dataset.name}") as say:
        say("rewriting observation.state")
        res = state_dataset(dataset, out, items, in_place=in_place, overwrite=overwrite)
    summary = {"source": str(dataset), "out": str(res.out), "backup": None if res.backup is None else str(res.backup),
               "episodes": res.episodes, "frames": res.frames, "added": res.added, "state_with": res.state_with,
               "state_names": res.state_names}
    if as_json:
        print_json(summary)
        return
    if quiet:
        return
    console.print(f"wrote {escape(str(res.out))}: observation.state {len(res.state_names) - len(res.added)} -> "
                  f"{len(res.state_names)} values (+ {escape(', '.join(res.added))}), {res.frames} frames; "
                  "nothing re-encoded")
    if res.backup is not None:
        console.print(f"the original is kept at {escape(str(res.backup))}")


app.command("annotate")(annotate_cmd)
