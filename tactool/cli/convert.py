"""`tactool convert`: logs -> one LeRobot v3.0 dataset."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from tactool.cli.common import ConvertProgress, console, err_console, preload_lerobot, print_json, progress_bar


def convert(
    logs: list[Path] = typer.Argument(..., help="Log files, bag folders, or folders that hold logs."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset folder to create."),
    mapping: Path | None = typer.Option(None, "--mapping", "-m", help="Topic -> role mapping file (YAML/JSON)."),
    task: str | None = typer.Option(None, "--task", help="Language instruction for every episode."),
    action: str = typer.Option("ee-next", "--action", help="ee-next | joint-next | spacemouse"),
    tactile_storage: str = typer.Option("video", "--tactile-storage",
                                        help="video (lossy, small) | image (lossless PNG)"),
    vcodec: str = typer.Option("libsvtav1", "--vcodec", help="Video codec (lerobot's default is libsvtav1)."),
    crf: int | None = typer.Option(None, "--crf", help="Codec quality (default: lerobot's)."),
    gate_resize: int | None = typer.Option(None, "--gate-resize",
                                           help="Compute rho on frames resized to N x N (the authors' code "
                                                "uses 224); default: raw frames."),
    gate_params: Path | None = typer.Option(None, "--gate-params",
                                            help="Gate parameters file from `tactool gate calibrate --write` "
                                                 "(default: the paper's m, s); recorded in the manifest."),
    stamps: str = typer.Option("auto", "--stamps", help="auto (header when sane) | header | log"),
    tolerance_ms: float = typer.Option(25.0, "--tolerance-ms",
                                       help="Nearest-frame distance beyond which a grid frame counts as a gap."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset at --out (and discard "
                                                             "what an interrupted run left)."),
    resume: bool = typer.Option(False, "--resume", help="Finish an interrupted run: logs whose finished episodes "
                                                       "it left (same content hash) are not converted again."),
    append: bool = typer.Option(False, "--append", help="Add the logs to the dataset at --out; logs already in "
                                                       "it (same content hash) are skipped."),
    salvage: bool = typer.Option(False, "--salvage", help="Convert the complete part of truncated MCAP files and "
                                                         "ROS1 bags (what was cut goes in the episode metadata)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Convert ROS1/ROS2 bags, MCAP files and folders into a LeRobot v3.0 dataset with the contact gate.

    Each log becomes one episode on a 30 Hz grid. Logs that cannot be read are listed and skipped; the
    exit status is non-zero if any was rejected.

    Examples:

      tactool convert logs/ --out datasets/peel

      tactool convert a.bag b.bag --out ds --mapping rig.yaml --task "peel the cucumber"

      tactool convert logs/ --out ds --tactile-storage image --overwrite

      tactool convert logs/ --out ds --gate-params gelsight.json

      tactool convert logs/ --out ds --resume        # after a crash or Ctrl-C

      tactool convert tuesday/ --out ds --append     # add a day's logs to a dataset
    """
    from tactool.convert import ConvertOptions
    from tactool.convert import convert as run
    from tactool.dataset.writer import WriterOptions
    from tactool.errors import TactoolError
    from tactool.gate import GateParams
    from tactool.gating.params_file import load_params_file
    from tactool.ingest import ACTION_MODES
    from tactool.sources import find_logs
    from tactool.sync import SyncSettings

    if action not in ACTION_MODES:
        raise TactoolError(f"--action {action!r}: choose one of {', '.join(ACTION_MODES)}")
    if tactile_storage not in ("video", "image"):
        raise TactoolError(f"--tactile-storage {tactile_storage!r}: choose video or image")
    if stamps not in ("auto", "header", "log"):
        raise TactoolError(f"--stamps {stamps!r}: choose auto, header or log")
    if overwrite and append:
        raise TactoolError("--overwrite and --append: choose one")
    if out.exists() and not (overwrite or append or resume):
        raise TactoolError(f"{out} already exists (use --overwrite to replace it, or --append to add to it)")
    for p in logs:
        if not p.exists():
            raise TactoolError(f"{p}: no such file or folder")
    gparams, calibration = load_params_file(gate_params) if gate_params else (GateParams(), None)
    if mapping is not None:
        from tactool.mapping import load_mapping_file

        load_mapping_file(mapping)  # a bad mapping file fails now, not after lerobot has loaded
    found = find_logs(logs)
    if not found:
        raise TactoolError(f"no logs found in {', '.join(map(str, logs))}")
    opts = ConvertOptions(
        mapping_file=mapping, task=task, action_mode=action,  # type: ignore[arg-type]
        sync=SyncSettings(stamp_policy=stamps, image_tolerance_ms=tolerance_ms),  # type: ignore[arg-type]
        writer=WriterOptions(tactile_storage=tactile_storage, vcodec=vcodec, crf=crf,  # type: ignore[arg-type]
                             gate=gparams, gate_calibration=calibration, gate_resize=gate_resize,
                             overwrite=overwrite),
        resume=resume, append=append, salvage=salvage,
    )
    preload_lerobot(quiet or as_json)
    with progress_bar(quiet or as_json) as bar:
        res = run(found, out, opts, ConvertProgress(bar))
    summary = {
        "out": None if res.out is None else str(res.out),
        "episodes": len(res.episodes), "frames": res.frames, "seconds": round(res.seconds, 2),
        "gate_share": round(res.gate_seconds / res.seconds, 4) if res.seconds else 0.0,
        "resumed": res.resumed, "skipped": res.skipped, "rejected": res.rejected,
    }
    if as_json:
        print_json(summary)
    else:
        if res.out is not None:
            resumed = f" ({res.resumed} from the interrupted run)" if res.resumed else ""
            console.print(f"wrote {len(res.episodes)} episode(s){resumed}, {res.frames} frames to {res.out} "
                          f"in {res.seconds:.1f} s")
        for s in res.skipped:
            console.print(f"skipped {escape(s['path'])}: {escape(s['reason'])}")
        if res.rejected:
            err_console.print(f"[red]{len(res.rejected)} log(s) rejected:[/red]")
            for r in res.rejected:
                err_console.print(f"  {escape(r['error'])}")
    if res.rejected or res.out is None:
        raise typer.Exit(1)
