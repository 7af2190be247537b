"""`tactool cluster convert` on datatrove's executors: LocalPipelineExecutor runs the tasks in processes of
this machine and the aggregate right after them; SlurmPipelineExecutor submits the tasks as a job array and
the aggregate as a job that depends on it (afterok)."""

from __future__ import annotations

import json
import shutil
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tactool.choices import Executor
from tactool.errors import DatasetError, Interrupted, TactoolError
from tactool.scale.cluster import (
    AggregateResult,
    Plan,
    aggregate,
    aggregated_from,
    logging_dir,
    make_plan,
    rank_state,
    read_plan,
    report_path,
    require_datatrove,
    save_plan,
    shard_dir,
)

if TYPE_CHECKING:
    from tactool.convert import ConvertOptions


@dataclass(frozen=True)
class SlurmOptions:
    partition: str
    time: str = "04:00:00"  # per task (sbatch --time)
    cpus_per_task: int = 4  # the four videos of an episode encode at once
    mem_per_cpu_gb: int = 2
    qos: str = ""  # empty: the cluster's default
    job_name: str = "tactool"
    env_command: str | None = None  # e.g. "module load python; source venv/bin/activate"
    venv: str | None = None  # an activate script; default: this interpreter's virtual environment
    sbatch_args: dict[str, str] = field(default_factory=dict)


@dataclass
class ClusterRun:
    executor: Executor
    plan: Plan
    skipped: list[int]  # ranks done before this run
    converted: list[int] = field(default_factory=list)
    aggregate: AggregateResult | None = None
    jobs: dict[str, str] = field(default_factory=dict)  # slurm: job ids


TasksProgress = Callable[[int, int], None]  # (tasks whose shard is done, tasks)


def _completed(workdir: Path, step: str, rank: int) -> bool:
    return (logging_dir(workdir, step) / "completions" / f"{rank:05d}").is_file()


def _prepare(logs: list[Path], out: Path, workdir: Path, opts: ConvertOptions, tasks: int | None,
             overwrite: bool) -> tuple[Plan, list[int]]:
    require_datatrove()
    workdir = workdir.resolve()
    if (workdir / "plan.json").exists() and tasks is None:
        tasks = read_plan(workdir).tasks  # a rerun without --tasks keeps the work folder's
    plan = save_plan(workdir, make_plan(logs, out, tasks, opts))
    if plan.out.exists() and not overwrite and aggregated_from(plan.out, plan) is None:
        raise DatasetError(f"{plan.out} already exists (use --overwrite to replace it)")
    done = [r for r in range(plan.tasks) if report_path(workdir, r).is_file() or _completed(workdir, "convert", r)]
    return plan, done


def run_local(logs: list[Path], out: Path, workdir: Path, opts: ConvertOptions, *, tasks: int | None = None,
              workers_per_task: int = 1, concurrency: int | None = None, overwrite: bool = False,
              progress: TasksProgress | None = None) -> ClusterRun:
    """All tasks on this machine (`concurrency` at once), then the aggregate. `progress` hears how many
    tasks are done while they run."""
    from tactool.dataset.writer import available_cores

    plan, done = _prepare(logs, out, workdir, opts, tasks, overwrite)
    workdir = workdir.resolve()
    from datatrove.executor import LocalPipelineExecutor

    from tactool.scale.steps import ConvertShard

    cores = opts.writer.cores or available_cores()
    at_once = min(plan.tasks, concurrency or max(1, cores // max(1, workers_per_task)))
    step = ConvertShard(str(workdir), opts, workers_per_task, max(1, cores // at_once))
    ex = LocalPipelineExecutor(pipeline=[step], tasks=plan.tasks, workers=at_once,
                               logging_dir=str(logging_dir(workdir, "convert")), start_method=_start_method())
    try:
        with _watching(workdir, plan.tasks, progress):
            ex.run()
    except (KeyboardInterrupt, Interrupted) as err:
        raise Interrupted(f"interrupted: the finished shards and episodes stay in {workdir}; run the same command "
                          "to finish") from err
    except Exception as err:
        failed = [r for r in range(plan.tasks) if not report_path(workdir, r).is_file()]
        raise DatasetError(f"{workdir}: task(s) {', '.join(map(str, failed))} did not finish ({err}); their logs "
                           f"are in {logging_dir(workdir, 'convert') / 'logs'}; run the same command again: finished "
                           "shards are skipped") from err
    run = ClusterRun("local", plan, done, [r for r in range(plan.tasks) if r not in done])
    run.aggregate = aggregate(workdir, plan.out, overwrite=overwrite, executor="local")
    return run


@contextmanager
def _watching(workdir: Path, tasks: int, progress: TasksProgress | None, every_s: float = 0.5) -> Iterator[None]:
    """Tell `progress` the tasks done so far, from a thread, while the executor's processes write the shard
    reports (the executor itself reports nothing until every task has ended)."""
    if progress is None:
        yield
        return

    def done() -> int:
        return sum(report_path(workdir, r).is_file() for r in range(tasks))

    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(every_s):
            progress(done(), tasks)

    progress(done(), tasks)
    thread = threading.Thread(target=poll, name="tactool-tasks-done", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        progress(done(), tasks)


def _start_method() -> str:
    """Task processes are forked from datatrove's fork server (multiprocess), never from this process with its
    threads; the server imports lerobot once, so the tasks do not each pay for it."""
    import multiprocess

    if "forkserver" not in multiprocess.get_all_start_methods():
        return "spawn"
    multiprocess.get_context("forkserver").set_forkserver_preload(
        ["lerobot.datasets.lerobot_dataset", "tactool.convert", "tactool.scale.steps"])
    return "forkserver"


def slurm_executors(plan: Plan, workdir: Path, opts: ConvertOptions, slurm: SlurmOptions, *,
                    workers_per_task: int = 1, concurrency: int | None = None,
                    overwrite: bool = False) -> tuple[Any, Any]:
    """The convert job array and the aggregate job that depends on it (nothing is submitted yet)."""
    from datatrove.executor import SlurmPipelineExecutor

    from tactool.scale.steps import AggregateShards, ConvertShard

    venv = slurm.venv
    if venv is None and slurm.env_command is None and sys.prefix != sys.base_prefix:
        venv = str(Path(sys.prefix) / "bin" / "activate")  # the jobs run the tactool that submits them
    common: dict[str, Any] = {
        "time": slurm.time, "partition": slurm.partition, "qos": slurm.qos, "env_command": slurm.env_command,
        "venv_path": venv, "sbatch_args": dict(slurm.sbatch_args),
        "slurm_logs_folder": str(workdir / "logs" / "slurm"), "mail_user": None,
    }
    conv = SlurmPipelineExecutor(
        pipeline=[ConvertShard(str(workdir), opts, workers_per_task, None)], tasks=plan.tasks,
        cpus_per_task=slurm.cpus_per_task, mem_per_cpu_gb=slurm.mem_per_cpu_gb,
        workers=concurrency or -1, job_name=f"{slurm.job_name}-convert",
        logging_dir=str(logging_dir(workdir, "convert")), **common)
    agg = SlurmPipelineExecutor(
        pipeline=[AggregateShards(str(workdir), str(plan.out), overwrite, "slurm")], tasks=1, depends=conv,
        cpus_per_task=2, mem_per_cpu_gb=max(2, slurm.mem_per_cpu_gb), job_name=f"{slurm.job_name}-aggregate",
        logging_dir=str(logging_dir(workdir, "aggregate")), **common)
    return conv, agg


def submit_slurm(logs: list[Path], out: Path, workdir: Path, opts: ConvertOptions, slurm: SlurmOptions, *,
                 tasks: int | None = None, workers_per_task: int = 1, concurrency: int | None = None,
                 overwrite: bool = False) -> ClusterRun:
    """Submit the tasks that are not done and the aggregate after them; returns at once with the job ids."""
    if shutil.which("sbatch") is None:
        raise TactoolError("sbatch not found: --executor slurm submits jobs, so run it where Slurm's commands are "
                           "(a login node); --executor local runs the same tasks on this machine")
    plan, done = _prepare(logs, out, workdir, opts, tasks, overwrite)
    workdir = workdir.resolve()
    if not plan.out.exists() or overwrite:  # datatrove skips a completed step: make it aggregate again
        (logging_dir(workdir, "aggregate") / "completions" / "00000").unlink(missing_ok=True)
    conv, agg = slurm_executors(plan, workdir, opts, slurm, workers_per_task=workers_per_task,
                                concurrency=concurrency, overwrite=overwrite)
    agg.run()  # submits the convert array first (its dependency), then the aggregate
    run = ClusterRun("slurm", plan, done, [r for r in range(plan.tasks) if r not in done])
    run.jobs = {"convert": str(conv.job_id), "aggregate": str(agg.job_id)}
    return run


def status(workdir: Path) -> dict[str, Any]:
    """Where a cluster run stands: each rank's state and counts, and the aggregate."""
    workdir = workdir.resolve()
    plan = read_plan(workdir)
    ranks = []
    for r in range(plan.tasks):
        rep = json.loads(report_path(workdir, r).read_text()) if report_path(workdir, r).is_file() else None
        log = logging_dir(workdir, "convert") / "logs" / f"task_{r:05d}.log"
        ranks.append({"rank": r, "state": rank_state(workdir, plan, r), "logs": len(plan.rank_logs(r)),
                      "episodes": rep["episodes"] if rep else None,
                      "rejected": len(rep["rejected"]) if rep else None,
                      "completed": _completed(workdir, "convert", r), "shard": str(shard_dir(workdir, r)),
                      "log": str(log) if log.is_file() else None})
    agg = aggregated_from(plan.out, plan)
    return {"workdir": str(workdir), "out": str(plan.out), "tasks": plan.tasks, "logs": len(plan.logs),
            "done": sum(1 for x in ranks if x["state"] == "done"), "ranks": ranks,
            "aggregated": agg is not None, "episodes": agg[0] if agg else None}
