"""`tactool convert`: logs -> one LeRobot v3.0 dataset; `tactool cluster`: the same, sharded over the tasks
of a datatrove executor (this machine, or a Slurm cluster) and aggregated."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.markup import escape

from tactool.cli.common import ConvertProgress, console, err_console, preload_lerobot, print_json, progress_bar

if TYPE_CHECKING:
    from rich.progress import Progress

    from tactool.convert import ConvertOptions

# The options that decide what an episode holds, shared by `convert` and `cluster convert`.
MAPPING = typer.Option(None, "--mapping", "-m", help="Topic -> role mapping file (YAML/JSON).")
TASK = typer.Option(None, "--task", help="Language instruction for every episode.")
ACTION = typer.Option("ee-next", "--action", help="ee-next | joint-next | spacemouse")
TACTILE_STORAGE = typer.Option("video", "--tactile-storage", help="video (lossy, small) | image (lossless PNG)")
VCODEC = typer.Option("libsvtav1", "--vcodec", help="Video codec (lerobot's default is libsvtav1).")
CRF = typer.Option(None, "--crf", help="Codec quality (default: lerobot's).")
GATE_RESIZE = typer.Option(None, "--gate-resize", help="Compute rho on frames resized to N x N (the authors' code "
                                                       "uses 224); default: raw frames.")
GATE_PARAMS = typer.Option(None, "--gate-params", help="Gate parameters file from `tactool gate calibrate --write` "
                                                       "(default: the paper's m, s); recorded in the manifest.")
STAMPS = typer.Option("auto", "--stamps", help="auto (header when sane) | header | log")
TOLERANCE_MS = typer.Option(25.0, "--tolerance-ms",
                            help="Nearest-frame distance beyond which a grid frame counts as a gap.")
SALVAGE = typer.Option(False, "--salvage", help="Convert the complete part of truncated MCAP files and ROS1 bags "
                                                "(what was cut goes in the episode metadata).")
AS_JSON = typer.Option(False, "--json", help="Print the result as JSON.")
QUIET = typer.Option(False, "--quiet", "-q", help="No progress bar.")


def _options(mapping: Path | None, task: str | None, action: str, tactile_storage: str, vcodec: str,
             crf: int | None, gate_resize: int | None, gate_params: Path | None, stamps: str, tolerance_ms: float,
             salvage: bool, **rest: Any) -> ConvertOptions:
    """Checked conversion options; a bad value fails here, before lerobot loads or any log is read."""
    from tactool.convert import ConvertOptions
    from tactool.dataset.writer import WriterOptions
    from tactool.errors import TactoolError
    from tactool.gate import GateParams
    from tactool.gating.params_file import load_params_file
    from tactool.ingest import ACTION_MODES
    from tactool.sync import SyncSettings

    if action not in ACTION_MODES:
        raise TactoolError(f"--action {action!r}: choose one of {', '.join(ACTION_MODES)}")
    if tactile_storage not in ("video", "image"):
        raise TactoolError(f"--tactile-storage {tactile_storage!r}: choose video or image")
    if stamps not in ("auto", "header", "log"):
        raise TactoolError(f"--stamps {stamps!r}: choose auto, header or log")
    gparams, calibration = load_params_file(gate_params) if gate_params else (GateParams(), None)
    if mapping is not None:
        from tactool.mapping import load_mapping_file

        load_mapping_file(mapping)  # a bad mapping file fails now, not after lerobot has loaded
    return ConvertOptions(
        mapping_file=mapping, task=task, action_mode=action,  # type: ignore[arg-type]
        sync=SyncSettings(stamp_policy=stamps, image_tolerance_ms=tolerance_ms),  # type: ignore[arg-type]
        writer=WriterOptions(tactile_storage=tactile_storage, vcodec=vcodec, crf=crf,  # type: ignore[arg-type]
                             gate=gparams, gate_calibration=calibration, gate_resize=gate_resize,
                             overwrite=rest.get("overwrite", False)),
        resume=rest.get("resume", False), append=rest.get("append", False), salvage=salvage,
        workers=rest.get("workers", 1),
    )


def _found(logs: list[Path]) -> list[Path]:
    from tactool.errors import TactoolError
    from tactool.sources import find_logs

    for p in logs:
        if not p.exists():
            raise TactoolError(f"{p}: no such file or folder")
    found = find_logs(logs)
    if not found:
        raise TactoolError(f"no logs found in {', '.join(map(str, logs))}")
    return found


class PoolProgress:
    """Progress of `--workers N`: one bar of logs done (episodes take their places in log order)."""

    def __init__(self, bar: Progress, total: int, workers: int) -> None:
        self.bar = bar
        self.task = bar.add_task(f"{total} logs, {workers} workers", total=total)

    def log_started(self, path: Path, index: int, total: int, frames: int) -> None:
        pass

    def frame_done(self, done: int) -> None:
        pass

    def log_finished(self, path: Path, error: str | None) -> None:
        if error is not None:
            err_console.print(f"[red]rejected[/red] {escape(error)}")
        self.bar.advance(self.task)


def convert(
    logs: list[Path] = typer.Argument(..., help="Log files, bag folders, or folders that hold logs."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset folder to create."),
    mapping: Path | None = MAPPING,
    task: str | None = TASK,
    action: str = ACTION,
    tactile_storage: str = TACTILE_STORAGE,
    vcodec: str = VCODEC,
    crf: int | None = CRF,
    gate_resize: int | None = GATE_RESIZE,
    gate_params: Path | None = GATE_PARAMS,
    stamps: str = STAMPS,
    tolerance_ms: float = TOLERANCE_MS,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset at --out (and discard "
                                                             "what an interrupted run left)."),
    resume: bool = typer.Option(False, "--resume", help="Finish an interrupted run: logs whose finished episodes "
                                                       "it left (same content hash) are not converted again."),
    append: bool = typer.Option(False, "--append", help="Add the logs to the dataset at --out; logs already in "
                                                       "it (same content hash) are skipped."),
    salvage: bool = SALVAGE,
    workers: int = typer.Option(1, "--workers", "-j", min=1, help="Convert this many logs at once, each in a "
                                "process of its own (the cores are shared among them); the dataset is the same "
                                "as with one."),
    as_json: bool = AS_JSON,
    quiet: bool = QUIET,
) -> None:
    """Convert ROS1/ROS2 bags, MCAP files and folders into a LeRobot v3.0 dataset with the contact gate.

    Each log becomes one episode on a 30 Hz grid. Logs that cannot be read are listed and skipped; the
    exit status is non-zero if any was rejected.

    Examples:

      tactool convert logs/ --out datasets/peel

      tactool convert a.bag b.bag --out ds --mapping rig.yaml --task "peel the cucumber"

      tactool convert logs/ --out ds --tactile-storage image --overwrite

      tactool convert logs/ --out ds --gate-params gelsight.json

      tactool convert logs/ --out ds --workers 4      # four logs at once (docs/SCALE.md)

      tactool convert logs/ --out ds --resume        # after a crash or Ctrl-C

      tactool convert tuesday/ --out ds --append     # add a day's logs to a dataset
    """
    from tactool.convert import convert as run
    from tactool.errors import TactoolError

    if overwrite and append:
        raise TactoolError("--overwrite and --append: choose one")
    if out.exists() and not (overwrite or append or resume):
        raise TactoolError(f"{out} already exists (use --overwrite to replace it, or --append to add to it)")
    found = _found(logs)
    opts = _options(mapping, task, action, tactile_storage, vcodec, crf, gate_resize, gate_params, stamps,
                    tolerance_ms, salvage, overwrite=overwrite, resume=resume, append=append, workers=workers)
    preload_lerobot(quiet or as_json)
    with progress_bar(quiet or as_json) as bar:
        parallel = workers > 1 and len(found) > 1
        res = run(found, out, opts, PoolProgress(bar, len(found), min(workers, len(found))) if parallel
                  else ConvertProgress(bar))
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
        _print_rejected(res.rejected)
    if res.rejected or res.out is None:
        raise typer.Exit(1)


def _print_rejected(rejected: list[dict[str, str]]) -> None:
    if rejected:
        err_console.print(f"[red]{len(rejected)} log(s) rejected:[/red]")
        for r in rejected:
            err_console.print(f"  {escape(r['error'])}")


cluster_app = typer.Typer(
    help="Convert on a cluster engine (datatrove): the logs are split into tasks that each write a shard "
         "dataset, then the shards are aggregated into one dataset. Resumable; see docs/SCALE.md.",
    no_args_is_help=True)


@cluster_app.command("convert")
def cluster_convert(
    logs: list[Path] = typer.Argument(..., help="Log files, bag folders, or folders that hold logs."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset folder the shards are aggregated into."),
    workdir: Path = typer.Option(..., "--workdir", "-w", help="Work folder: the plan, the shard datasets and the "
                                 "engine's logs (on a cluster: a filesystem every node sees)."),
    executor: str = typer.Option("local", "--executor", "-e", help="local (processes on this machine) | slurm "
                                 "(a job array, and the aggregate as a job after it)."),
    tasks: int | None = typer.Option(None, "--tasks", "-t", min=1, help="Number of tasks (shards); task r gets "
                                     "the r-th contiguous block of the logs (default: one per log; a rerun keeps "
                                     "the work folder's)."),
    workers_per_task: int = typer.Option(1, "--workers-per-task", min=1,
                                         help="Processes each task converts with (convert --workers)."),
    concurrency: int | None = typer.Option(None, "--concurrency", min=1, help="Tasks running at once (local: "
                                           "cores / workers per task; slurm: no limit)."),
    mapping: Path | None = MAPPING,
    task: str | None = TASK,
    action: str = ACTION,
    tactile_storage: str = TACTILE_STORAGE,
    vcodec: str = VCODEC,
    crf: int | None = CRF,
    gate_resize: int | None = GATE_RESIZE,
    gate_params: Path | None = GATE_PARAMS,
    stamps: str = STAMPS,
    tolerance_ms: float = TOLERANCE_MS,
    salvage: bool = SALVAGE,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset at --out."),
    slurm_partition: str | None = typer.Option(None, "--slurm-partition", help="Slurm partition (required "
                                               "with --executor slurm)."),
    slurm_time: str = typer.Option("04:00:00", "--slurm-time", help="Time limit of each task."),
    slurm_cpus: int = typer.Option(4, "--slurm-cpus-per-task", min=1, help="CPUs of each task."),
    slurm_mem: int = typer.Option(2, "--slurm-mem-per-cpu-gb", min=1, help="Memory per CPU, GB."),
    slurm_qos: str = typer.Option("", "--slurm-qos", help="Slurm QOS (default: the cluster's)."),
    slurm_job_name: str = typer.Option("tactool", "--slurm-job-name", help="Job name prefix."),
    slurm_env: str | None = typer.Option(None, "--slurm-env-command", help="Shell line that sets up the "
                                         "environment in each job (modules, conda)."),
    slurm_venv: str | None = typer.Option(None, "--slurm-venv", help="activate script sourced in each job "
                                          "(default: this interpreter's virtual environment)."),
    slurm_args: list[str] = typer.Option([], "--slurm-sbatch-arg", help="Extra sbatch option KEY=VALUE "
                                         "(repeatable), e.g. account=myproj."),
    as_json: bool = AS_JSON,
    quiet: bool = QUIET,
) -> None:
    """Convert logs as datatrove tasks, each into a shard dataset, then aggregate the shards in order.

    The result is the dataset `tactool convert` makes of the same logs. A rerun of the same command skips
    the finished tasks and redoes the failed or missing ones; the aggregate refuses while a shard is
    missing. With --executor slurm the command submits the jobs and returns.

    Examples:

      tactool cluster convert logs/ --out ds --workdir work --tasks 4

      tactool cluster convert /data/logs -o /data/ds -w /data/work -e slurm --tasks 200 --slurm-partition cpu

      tactool cluster status --workdir work
    """
    from tactool.errors import TactoolError
    from tactool.scale.engine import SlurmOptions, run_local, submit_slurm

    if executor not in ("local", "slurm"):
        raise TactoolError(f"--executor {executor!r}: choose local or slurm")
    if executor == "slurm" and not slurm_partition:
        raise TactoolError("--executor slurm needs --slurm-partition")
    extra = {}
    for kv in slurm_args:
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise TactoolError(f"--slurm-sbatch-arg {kv!r}: expected KEY=VALUE")
        extra[key.lstrip("-")] = value
    found = _found(logs)
    opts = _options(mapping.resolve() if mapping else None, task, action, tactile_storage, vcodec, crf,
                    gate_resize, gate_params, stamps, tolerance_ms, salvage)  # tasks may run in another folder
    if executor == "local":
        preload_lerobot(quiet or as_json)
        with progress_bar(quiet or as_json) as bar, _TasksDone(bar, workdir, quiet or as_json):
            run = run_local(found, out, workdir, opts, tasks=tasks, workers_per_task=workers_per_task,
                            concurrency=concurrency, overwrite=overwrite)
    else:
        assert slurm_partition is not None
        slurm = SlurmOptions(partition=slurm_partition, time=slurm_time, cpus_per_task=slurm_cpus,
                             mem_per_cpu_gb=slurm_mem, qos=slurm_qos, job_name=slurm_job_name,
                             env_command=slurm_env, venv=slurm_venv, sbatch_args=extra)
        run = submit_slurm(found, out, workdir, opts, slurm, tasks=tasks, workers_per_task=workers_per_task,
                           concurrency=concurrency, overwrite=overwrite)
    agg = run.aggregate
    summary = {
        "executor": run.executor, "workdir": str(workdir.resolve()), "out": str(run.plan.out),
        "tasks": run.plan.tasks, "logs": len(run.plan.logs), "skipped_tasks": run.skipped,
        "converted_tasks": run.converted, "jobs": run.jobs,
        **({"episodes": agg.episodes, "frames": agg.frames, "rejected": agg.rejected,
            "up_to_date": agg.up_to_date, "aggregate_seconds": round(agg.seconds, 2)} if agg else {}),
    }
    if as_json:
        print_json(summary)
    elif agg is not None:
        skipped = f", {len(run.skipped)} done before" if run.skipped else ""
        what = "is up to date" if agg.up_to_date else "written"
        console.print(f"{escape(str(agg.out))} {what}: {agg.episodes} episode(s), {agg.frames} frames from "
                      f"{run.plan.tasks} task(s){skipped}")
        _print_rejected(agg.rejected)
    else:
        console.print(f"submitted {len(run.converted)} of {run.plan.tasks} task(s) as job {run.jobs['convert']}"
                      f" and the aggregate as job {run.jobs['aggregate']} (after it); "
                      f"follow with: tactool cluster status --workdir {escape(str(workdir))}")
    if agg is not None and agg.rejected:
        raise typer.Exit(1)


@cluster_app.command("aggregate")
def cluster_aggregate(
    workdir: Path = typer.Option(..., "--workdir", "-w", help="Work folder of `tactool cluster convert`."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Dataset folder (default: the one the plan names)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset at --out."),
    as_json: bool = AS_JSON,
) -> None:
    """Aggregate the shard datasets of a work folder into one dataset (what the last job of a run does).

    Refuses, naming the shard, while a task has not finished.

    Examples:

      tactool cluster aggregate --workdir work

      tactool cluster aggregate --workdir work --out ds-copy
    """
    from tactool.scale.cluster import aggregate

    res = aggregate(workdir, out, overwrite=overwrite)
    if as_json:
        print_json({"out": str(res.out), "episodes": res.episodes, "frames": res.frames, "rejected": res.rejected,
                    "up_to_date": res.up_to_date, "seconds": round(res.seconds, 2)})
    else:
        console.print(f"{escape(str(res.out))} {'is up to date' if res.up_to_date else 'written'}: "
                      f"{res.episodes} episode(s), {res.frames} frames")
        _print_rejected(res.rejected)
    if res.rejected:
        raise typer.Exit(1)


@cluster_app.command("status")
def cluster_status(
    workdir: Path = typer.Option(..., "--workdir", "-w", help="Work folder of `tactool cluster convert`."),
    as_json: bool = AS_JSON,
) -> None:
    """Where a cluster run stands: each task's state (done, partial, missing), its episodes and rejected logs.

    Examples:

      tactool cluster status --workdir work

      tactool cluster status --workdir work --json | jq '.ranks[] | select(.state != "done")'
    """
    from rich.table import Table

    from tactool.scale.engine import status

    st = status(workdir)
    if as_json:
        print_json(st)
        return
    table = Table("rank", "state", "logs", "episodes", "rejected", "task log")
    for r in st["ranks"]:
        table.add_row(str(r["rank"]), r["state"], str(r["logs"]), "" if r["episodes"] is None else str(r["episodes"]),
                      "" if r["rejected"] is None else str(r["rejected"]), escape(r["log"] or ""))
    console.print(table)
    agg = f"aggregated: {st['episodes']} episode(s)" if st["aggregated"] else "not aggregated"
    console.print(f"{st['done']} of {st['tasks']} task(s) done; {escape(st['out'])} {agg}")


class _TasksDone:
    """A bar of the tasks whose shard is done, read from the work folder while the executor runs."""

    def __init__(self, bar: Progress, workdir: Path, quiet: bool) -> None:
        import threading

        self.bar, self.workdir, self.quiet = bar, workdir, quiet
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        from tactool.scale.cluster import read_plan, report_path

        task = None
        while not self.stop.wait(0.5):
            try:
                plan = read_plan(self.workdir)
            except Exception:
                continue  # not written yet
            if task is None:
                task = self.bar.add_task(f"{plan.tasks} tasks", total=plan.tasks)
            done = sum(report_path(self.workdir, r).is_file() for r in range(plan.tasks))
            self.bar.update(task, completed=done)

    def __enter__(self) -> None:
        if not self.quiet:
            self.thread.start()

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join()
