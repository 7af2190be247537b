"""`tactool view`: episodes of a dataset or a raw log in the Rerun viewer."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.markup import escape

from tactool.cli.common import (
    EpisodesOpt,
    JsonOpt,
    MappingOpt,
    QuietOpt,
    RepoIdOpt,
    RootOpt,
    console,
    dataset_arg,
    err_console,
    index_list,
    print_json,
    usage_error,
)


def view(
    path: Path | None = typer.Argument(
        None, show_default=False, help="A LeRobot dataset folder, or a log (bag, MCAP, folder log). Or give "
        "--repo-id."),
    repo_id: RepoIdOpt = None,
    root: RootOpt = None,
    episodes_spec: EpisodesOpt = None,
    episode: list[int] = typer.Option([], "--episode", hidden=True, help="One episode (repeatable); --episodes "
                                      "takes them all at once."),
    spawn: bool = typer.Option(False, "--spawn", help="Open the native Rerun viewer."),
    save: Path | None = typer.Option(None, "--save", help="Write the recording to FILE.rrd (several episodes: "
                                     "FILE-episode_N.rrd each)."),
    serve: bool = typer.Option(False, "--serve", help="Host a gRPC server and the web viewer; prints the URL."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address the --serve gRPC server binds to."),
    port: int = typer.Option(9876, "--port", help="gRPC port (--serve, --spawn)."),
    web_port: int = typer.Option(9090, "--web-port", help="Web viewer port (--serve)."),
    mapping: MappingOpt = None,
    predictions: Path | None = typer.Option(None, "--predictions", help="predictions.parquet of `tactool infer` "
                                            "(or its folder) to show over the episode (dataset only)."),
    no_diff: bool = typer.Option(False, "--no-diff", help="Skip the tactile difference images (no decoding)."),
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Put episodes into the Rerun viewer: cameras, tactile views and their differences, rho and g with
    the contact phases, state, action, SpaceMouse, sync skew, the task and the episode's metadata.

    Without --spawn/--save/--serve it spawns the viewer where a display exists and saves
    PATH_NAME-episode_N.rrd in the current folder otherwise.

    Examples:

      tactool view datasets/peel --episodes 3

      tactool view datasets/peel -e 0,1 --save peel.rrd

      tactool view logs/run.bag --save run.rrd

      tactool view datasets/peel --serve --host 0.0.0.0

      tactool view datasets/peel -e 3 --predictions infer/predictions.parquet
    """
    path = dataset_arg(path, repo_id, root)
    sinks = [s for s, on in (("spawn", spawn), ("save", save is not None), ("serve", serve)) if on]
    if len(sinks) > 1:
        raise usage_error("choose one of them", "--spawn", "--save", "--serve")
    from tactool.dataset.reader import is_dataset
    from tactool.errors import TactoolError
    from tactool.viz import session
    from tactool.viz.content import from_dataset, from_log

    if not path.exists():
        raise TactoolError(f"{path}: no such file or folder")
    sink = sinks[0] if sinks else session.default_sink()
    dataset = is_dataset(path)
    chosen = sorted({*(index_list(episodes_spec) or []), *episode})
    if not dataset and chosen:
        raise usage_error(f"{path} is a log, which is one episode; --episodes applies to datasets", "--episodes")
    episodes = chosen or [0]
    if predictions is not None and (not dataset or len(episodes) != 1):
        raise usage_error("applies to one episode of a dataset", "--predictions")
    started = time.perf_counter()
    views = []
    with err_console.status("reading") as status:
        for i in episodes:
            if not (quiet or as_json):
                status.update(f"reading episode {i}" if dataset else f"reading {path.name}")
            views.append(from_dataset(path, i, diffs=not no_diff) if dataset
                         else from_log(path, mapping, diffs=not no_diff))
            if predictions is not None:
                from tactool.viz.predictions import add_predictions

                add_predictions(views[-1], predictions, i)
    out: dict[str, object] = {"source": str(path), "episodes": episodes if dataset else None, "sink": sink}
    if sink == "save":
        target = save or Path(f"{path.stem if not dataset else path.name}-episode_{episodes[0]}.rrd")
        written = session.save(views, session.rrd_paths(target, episodes))
        out["files"] = [str(p) for p in written]
        out["bytes"] = sum(p.stat().st_size for p in written)
    elif sink == "spawn":
        session.spawn(views, port=port)
    out["seconds"] = round(time.perf_counter() - started, 2)
    if sink == "serve":
        from tactool.viz.serve import serve_forever

        def ready(uri: str, url: str) -> None:
            out.update(grpc=uri, url=url)
            if as_json:
                print_json(out)
            else:
                console.print(f"serving {len(views)} recording(s): open {escape(url)}  (gRPC {escape(uri)}); "
                              "Ctrl-C stops")

        serve_forever(views, ready, host=host, port=port, web_port=web_port)
        return
    if as_json:
        print_json(out)
    elif not quiet:
        if sink == "save":
            for f in out["files"]:  # type: ignore[attr-defined]
                console.print(f"wrote {escape(str(f))}  (open it with `rerun {escape(str(f))}`)")
        else:
            console.print(f"sent {len(views)} episode(s) to the viewer")
