"""`tactool convert`: logs -> one LeRobot v3.0 dataset; `tactool cluster`: the same, sharded over the tasks
of a datatrove executor (this machine, or a Slurm cluster) and aggregated."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape

from tactool.choices import ActionMode, Executor, ImageFit, StampPolicy, TactileStorage
from tactool.cli.common import (
    ConvertProgress,
    JsonOpt,
    MappingOpt,
    OverwriteOpt,
    QuietOpt,
    console,
    err_console,
    preload_lerobot,
    print_json,
    progress_bar,
    usage_error,
)

if TYPE_CHECKING:
    from rich.progress import Progress

    from tactool.convert import ConvertOptions

# The options that decide what an episode holds, shared by `convert` and `cluster convert`.
TaskOpt = Annotated[str | None, typer.Option("--task", help="Language instruction for every episode.")]
ActionOpt = Annotated[ActionMode, typer.Option("--action", help="The action of a frame: the next end-effector "
                                               "pose, the next joint positions, or the SpaceMouse command; auto: "
                                               "the end-effector pose where the log gives one (or --urdf derives "
                                               "it), else the joints.")]
UrdfOpt = Annotated[Path | None, typer.Option("--urdf", help="The robot's URDF: the end-effector pose from its "
                                              "forward kinematics, for logs of joint positions only (tactool "
                                              "knows the Panda's; no other robot gets one without it).")]
ExtrasOpt = Annotated[str | None, typer.Option("--extras", help="Also keep, from the robot state message, "
                                               "wrench (its external wrench estimate, as observation.wrench) "
                                               "and/or effort (joint torques, as observation.effort): "
                                               "comma-separated. A wrench topic of its own is always kept.")]
EeLinkOpt = Annotated[str | None, typer.Option("--ee-link", help="The URDF link that is the end effector "
                                               "(default: the end of its longest chain of moving joints).")]
TactileStorageOpt = Annotated[TactileStorage, typer.Option("--tactile-storage", help="video (lossy, small) or "
                                                           "image (lossless PNG).")]
VcodecOpt = Annotated[str, typer.Option("--vcodec", help="Video codec (lerobot's default is libsvtav1).")]
CrfOpt = Annotated[int | None, typer.Option("--crf", help="Codec quality (default: lerobot's).")]
GateResizeOpt = Annotated[int | None, typer.Option("--gate-resize", help="Compute rho on frames resized to N x N "
                                                   "(the authors' code uses 224); default: raw frames.")]
GateParamsOpt = Annotated[Path | None, typer.Option("--gate-params", help="Gate parameters file from `tactool "
                                                    "gate calibrate --write` (default: the paper's m, s); recorded "
                                                    "in the manifest.")]
StampsOpt = Annotated[StampPolicy, typer.Option("--stamps", help="Message times: auto (header stamps when sane), "
                                                "header or log.")]
ToleranceOpt = Annotated[float, typer.Option("--tolerance-ms", help="Nearest-frame distance beyond which a grid "
                                             "frame counts as a gap.")]
SalvageOpt = Annotated[bool, typer.Option("--salvage", help="Convert the complete part of truncated MCAP files "
                                          "and ROS1 bags (what was cut goes in the episode metadata).")]
FpsOpt = Annotated[int, typer.Option("--fps", min=1, max=1000, help="Grid rate of the dataset [Hz]: one frame "
                                     "per 1/fps s.")]
RobotTypeOpt = Annotated[str | None, typer.Option("--robot-type", help="info.json's robot_type (default: what the "
                                                  "log's driver says, e.g. franka; else unknown).")]
ImageSizeOpt = Annotated[str | None, typer.Option("--image-size", metavar="HxW", help="Store every camera and "
                                                 "tactile view at HxW (stock policies such as Diffusion need one "
                                                 "size); the gate is still computed from the raw frames. "
                                                 "Default: as recorded.")]
ImageFitOpt = Annotated[ImageFit, typer.Option("--image-fit", help="With --image-size: pad (aspect ratio kept, "
                                               "black borders) or crop (aspect ratio kept, centre cut).")]
StateWithOpt = Annotated[str | None, typer.Option("--state-with", metavar="LIST", help="Append to observation.state, "
                                                  "comma-separated: gate, rho, wrench, effort (so stock lerobot "
                                                  "policies see contact).")]
LogsArg = Annotated[list[Path], typer.Argument(help="Log files, bag folders, or folders that hold logs.")]


def _options(mapping: Path | None, task: str | None, action: ActionMode, tactile_storage: TactileStorage,
             vcodec: str, crf: int | None, gate_resize: int | None, gate_params: Path | None, stamps: StampPolicy,
             tolerance_ms: float, salvage: bool, **rest: Any) -> ConvertOptions:
    """Checked conversion options; a bad file fails here, before lerobot loads or any log is read."""
    from tactool.contact.params_file import load_params_file
    from tactool.convert import ConvertOptions
    from tactool.core.gate import GateParams
    from tactool.core.sync import SyncSettings
    from tactool.dataset.writer import WriterOptions

    gparams, calibration = load_params_file(gate_params) if gate_params else (GateParams(), None)
    if rest.get("urdf") is not None:
        from tactool.convert.options import robot_model

        robot_model(rest["urdf"], rest.get("ee_link"))  # a bad URDF fails now, before any log is read
    if mapping is not None:
        from tactool.mapping import load_mapping_file

        load_mapping_file(mapping)  # a bad mapping file fails now, not after lerobot has loaded
    from tactool.core.imaging import parse_size
    from tactool.core.state_with import parse_state_with

    try:
        size = parse_size(rest["image_size"]) if rest.get("image_size") else None
        state_with = parse_state_with(rest.get("state_with"))
    except ValueError as err:
        raise usage_error(str(err), "--image-size" if "size" in str(err) else "--state-with") from err
    return ConvertOptions(
        mapping_file=mapping, task=task, action_mode=action, robot_type=rest.get("robot_type"),
        urdf=rest.get("urdf"), ee_link=rest.get("ee_link"), extras=_extras(rest.get("extras")),
        sync=SyncSettings(fps=rest.get("fps", 30), stamp_policy=stamps, image_tolerance_ms=tolerance_ms),
        writer=WriterOptions(tactile_storage=tactile_storage, vcodec=vcodec, crf=crf,
                             gate=gparams, gate_calibration=calibration, gate_resize=gate_resize,
                             overwrite=rest.get("overwrite", False), image_size=size,
                             image_fit=rest.get("image_fit", "pad"), state_with=state_with,
                             repo_id=rest.get("repo_id")),
        resume=rest.get("resume", False), append=rest.get("append", False), salvage=salvage,
        workers=rest.get("workers", 1),
    )


def _out_of(out: Path | None, repo_id: str | None) -> Path:
    """--out, else the folder lerobot resolves --repo-id to."""
    from tactool.dataset.location import check_repo_id, dataset_root

    if repo_id is not None:
        try:
            check_repo_id(repo_id)
        except ValueError as err:
            raise usage_error(str(err), "--repo-id") from err
    if out is not None:
        return out
    if repo_id is None:
        raise usage_error("give --out FOLDER or --repo-id USER/NAME", "--out", "--repo-id")
    return dataset_root(repo_id)


def _extras(text: str | None) -> tuple[str, ...]:
    from tactool.ingest import EXTRAS

    picked = tuple(dict.fromkeys(x.strip() for x in (text or "").split(",") if x.strip()))
    if bad := [x for x in picked if x not in EXTRAS]:
        raise usage_error(f"--extras {bad[0]!r}: choose from {', '.join(EXTRAS)}", "--extras")
    return picked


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
    logs: LogsArg,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Dataset folder to create (default with --repo-id: "
                                             "$HF_LEROBOT_HOME/USER/NAME, where lerobot looks for it).")] = None,
    repo_id: Annotated[str | None, typer.Option("--repo-id", help="The dataset's name USER/NAME for lerobot and the "
                                                "Hub (default: local/<folder>); recorded in the manifest.")] = None,
    mapping: MappingOpt = None,
    task: TaskOpt = None,
    action: ActionOpt = "auto",
    tactile_storage: TactileStorageOpt = "video",
    vcodec: VcodecOpt = "libsvtav1",
    crf: CrfOpt = None,
    gate_resize: GateResizeOpt = None,
    gate_params: GateParamsOpt = None,
    stamps: StampsOpt = "auto",
    tolerance_ms: ToleranceOpt = 25.0,
    fps: FpsOpt = 30,
    robot_type: RobotTypeOpt = None,
    urdf: UrdfOpt = None,
    ee_link: EeLinkOpt = None,
    extras: ExtrasOpt = None,
    image_size: ImageSizeOpt = None,
    image_fit: ImageFitOpt = "pad",
    state_with: StateWithOpt = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing dataset at --out (and discard "
                                            "what an interrupted run left).")] = False,
    resume: Annotated[bool, typer.Option("--resume", help="Finish an interrupted run: logs whose finished episodes "
                                         "it left (same content hash) are not converted again.")] = False,
    append: Annotated[bool, typer.Option("--append", help="Add the logs to the dataset at --out; logs already in "
                                         "it (same content hash) are skipped.")] = False,
    salvage: SalvageOpt = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Show what would be converted: each log's streams, the "
                                          "features they become, the mapping, what is left out or rejected; "
                                          "reads the logs' indexes only and writes nothing.")] = False,
    workers: Annotated[int, typer.Option("--workers", "-j", min=1, help="Convert this many logs at once, each in a "
                                         "process of its own (the cores are shared among them); the dataset is "
                                         "the same as with one.")] = 1,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Convert ROS1/ROS2 bags, MCAP files and folders into a LeRobot v3.0 dataset with the contact gate.

    Each log becomes one episode on a grid (30 Hz unless --fps). Logs that cannot be read are listed and skipped;
    the exit status is then 3 (the others converted) or 1 (none was).

    Examples:

      tactool convert logs/ --out datasets/peel

      tactool convert a.bag b.bag --out ds --mapping rig.yaml --task "peel the cucumber"

      tactool convert logs/ --out ds --tactile-storage image --overwrite

      tactool convert logs/ --out ds --gate-params gelsight.json

      tactool convert logs/ --out ds --workers 4      # four logs at once (docs/SCALE.md)

      tactool convert logs/ --out ds --resume        # after a crash or Ctrl-C

      tactool convert tuesday/ --out ds --append     # add a day's logs to a dataset

      tactool convert ur5_logs/ --out ds --fps 15 --robot-type ur5e --urdf ur5e.urdf

      tactool convert logs/ --out ds --image-size 240x320 --state-with gate,rho   # for stock lerobot policies

      tactool convert logs/ --out ds --dry-run       # what would be converted, nothing written

      tactool convert logs/ --repo-id me/peel        # into $HF_LEROBOT_HOME/me/peel, as lerobot-train finds it
    """
    from tactool.convert import convert as run
    from tactool.errors import TactoolError

    if overwrite and append:
        raise usage_error("choose one", "--overwrite", "--append")
    out = _out_of(out, repo_id)
    if out.exists() and not (overwrite or append or resume or dry_run):
        raise TactoolError(f"{out} already exists (use --overwrite to replace it, or --append to add to it)")
    found = _found(logs)
    opts = _options(mapping, task, action, tactile_storage, vcodec, crf, gate_resize, gate_params, stamps,
                    tolerance_ms, salvage, overwrite=overwrite, resume=resume, append=append, workers=workers,
                    fps=fps, robot_type=robot_type, urdf=urdf, ee_link=ee_link, extras=extras,
                    image_size=image_size, image_fit=image_fit, state_with=state_with, repo_id=repo_id)
    if dry_run:
        _dry_run(found, out, opts, as_json)
        return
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
        raise typer.Exit(_rejected_status(res.out is not None))


def _dry_run(found: list[Path], out: Path, opts: ConvertOptions, as_json: bool) -> None:
    from tactool.convert.dryrun import dry_run

    plan = dry_run(found, out, opts)
    if as_json:
        print_json(plan)
    else:
        console.print(f"{escape(str(out))}: {plan['target']}")
        for p in plan["logs"]:
            if "error" in p:
                err_console.print(f"[red]would reject[/red] {escape(p['error'])}")
                continue
            console.print(f"{escape(p['path'])} ({p['format']}, {p['duration_s']:.1f} s, about {p['frames_about']} "
                          f"frames): task {escape(repr(p['task']))}")
            for key, topic in p["features"].items():
                console.print(f"  {key:<34} <- {escape(topic)}")
            for role, topic in p["streams"].items():
                console.print(f"  {role:<34} <- {escape(topic)}")
            for lo in p["left_out"]:
                console.print(f"  [dim]left out {escape(lo['topic'])} ({escape(lo['msgtype'])}): "
                              f"{escape(lo['why'])}[/dim]")
        console.print(f"{plan['would_convert']} log(s) would be converted, {plan['would_reject']} rejected; "
                      "nothing was written")
    if plan["would_reject"]:
        raise typer.Exit(_rejected_status(plan["would_convert"] > 0))


def _rejected_status(written: bool) -> int:
    """3 when the dataset was written without the rejected logs, 1 when nothing was."""
    from tactool.errors import EXIT_ERROR, EXIT_PARTIAL

    return EXIT_PARTIAL if written else EXIT_ERROR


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
    logs: LogsArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset folder the shards are aggregated into.")],
    workdir: Annotated[Path, typer.Option("--workdir", "-w", help="Work folder: the plan, the shard datasets and "
                                          "the engine's logs (on a cluster: a filesystem every node sees).")],
    executor: Annotated[Executor, typer.Option("--executor", help="local (processes on this machine) or "
                                               "slurm (a job array, and the aggregate as a job after it).")] = "local",
    tasks: Annotated[int | None, typer.Option("--tasks", min=1, help="Number of tasks (shards); task r gets "
                                              "the r-th contiguous block of the logs (default: one per log; a rerun "
                                              "keeps the work folder's).")] = None,
    workers_per_task: Annotated[int, typer.Option("--workers-per-task", min=1, help="Processes each task converts "
                                                  "with (convert --workers).")] = 1,
    concurrency: Annotated[int | None, typer.Option("--concurrency", min=1, help="Tasks running at once (local: "
                                                    "cores / workers per task; slurm: no limit).")] = None,
    mapping: MappingOpt = None,
    task: TaskOpt = None,
    action: ActionOpt = "auto",
    tactile_storage: TactileStorageOpt = "video",
    vcodec: VcodecOpt = "libsvtav1",
    crf: CrfOpt = None,
    gate_resize: GateResizeOpt = None,
    gate_params: GateParamsOpt = None,
    stamps: StampsOpt = "auto",
    tolerance_ms: ToleranceOpt = 25.0,
    fps: FpsOpt = 30,
    robot_type: RobotTypeOpt = None,
    urdf: UrdfOpt = None,
    ee_link: EeLinkOpt = None,
    extras: ExtrasOpt = None,
    image_size: ImageSizeOpt = None,
    image_fit: ImageFitOpt = "pad",
    state_with: StateWithOpt = None,
    salvage: SalvageOpt = False,
    overwrite: OverwriteOpt = False,
    slurm_partition: Annotated[str | None, typer.Option("--slurm-partition", help="Slurm partition (required with "
                                                        "--executor slurm).")] = None,
    slurm_time: Annotated[str, typer.Option("--slurm-time", help="Time limit of each task.")] = "04:00:00",
    slurm_cpus: Annotated[int, typer.Option("--slurm-cpus-per-task", min=1, help="CPUs of each task.")] = 4,
    slurm_mem: Annotated[int, typer.Option("--slurm-mem-per-cpu-gb", min=1, help="Memory per CPU, GB.")] = 2,
    slurm_qos: Annotated[str, typer.Option("--slurm-qos", help="Slurm QOS (default: the cluster's).")] = "",
    slurm_job_name: Annotated[str, typer.Option("--slurm-job-name", help="Job name prefix.")] = "tactool",
    slurm_env: Annotated[str | None, typer.Option("--slurm-env-command", help="Shell line that sets up the "
                                                  "environment in each job (modules, conda).")] = None,
    slurm_venv: Annotated[str | None, typer.Option("--slurm-venv", help="activate script sourced in each job "
                                                   "(default: this interpreter's virtual environment).")] = None,
    slurm_args: Annotated[list[str] | None, typer.Option("--slurm-sbatch-arg", help="Extra sbatch option "
                                                         "KEY=VALUE (repeatable), e.g. account=myproj.")] = None,
    as_json: JsonOpt = False,
    quiet: QuietOpt = False,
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
    from tactool.scale.engine import SlurmOptions, run_local, submit_slurm

    if executor == "slurm" and not slurm_partition:
        raise usage_error("--executor slurm needs --slurm-partition", "--slurm-partition")
    extra = {}
    for kv in slurm_args or []:
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise usage_error(f"{kv!r}: expected KEY=VALUE", "--slurm-sbatch-arg")
        extra[key.lstrip("-")] = value
    found = _found(logs)
    opts = _options(mapping.resolve() if mapping else None, task, action, tactile_storage, vcodec, crf,
                    gate_resize, gate_params, stamps, tolerance_ms, salvage, fps=fps, robot_type=robot_type,
                    urdf=urdf.resolve() if urdf else None, ee_link=ee_link,
                    extras=extras, image_size=image_size, image_fit=image_fit,
                    state_with=state_with)  # tasks may run in another folder
    if executor == "local":
        preload_lerobot(quiet or as_json)
        with progress_bar(quiet or as_json) as bar:
            run = run_local(found, out, workdir, opts, tasks=tasks, workers_per_task=workers_per_task,
                            concurrency=concurrency, overwrite=overwrite,
                            progress=None if quiet or as_json else _TasksDone(bar))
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
        raise typer.Exit(_rejected_status(True))


@cluster_app.command("aggregate")
def cluster_aggregate(
    workdir: Annotated[Path, typer.Option("--workdir", "-w", help="Work folder of `tactool cluster convert`.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Dataset folder (default: the one the plan "
                                             "names).")] = None,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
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
        raise typer.Exit(_rejected_status(True))


@cluster_app.command("status")
def cluster_status(
    workdir: Annotated[Path, typer.Option("--workdir", "-w", help="Work folder of `tactool cluster convert`.")],
    as_json: JsonOpt = False,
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
    """A bar of the tasks whose shard is done (tactool.scale.engine's task progress)."""

    def __init__(self, bar: Progress) -> None:
        self.bar = bar
        self.task: Any = None

    def __call__(self, done: int, tasks: int) -> None:
        if self.task is None:
            self.task = self.bar.add_task(f"{tasks} tasks", total=tasks)
        self.bar.update(self.task, completed=done)
