"""The datatrove pipeline steps of `tactool cluster` (this module imports datatrove: load it only after
tactool.scale.cluster.require_datatrove()).

datatrove runs a step once per task with the task's rank; the executors pickle the steps (dill) to ship them
to their processes or Slurm jobs, so the steps hold only plain data: the work folder, the conversion
options, and how many processes and cores a task may use.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from datatrove.pipeline.base import PipelineStep
from datatrove.utils.logging import logger

from tactool.errors import DatasetError

if TYPE_CHECKING:
    from tactool.convert import ConvertOptions


class ConvertShard(PipelineStep):
    """Task `rank`: its contiguous block of the plan's logs -> the shard dataset shards/rank-XXXXX."""

    name = "convert logs into a shard dataset"
    type = "tactool"

    def __init__(self, workdir: str, opts: ConvertOptions, workers: int = 1, cores: int | None = None) -> None:
        super().__init__()
        self.workdir = workdir
        self.opts = opts
        self.workers = workers
        self.cores = cores  # None: what the task may run on (a Slurm allocation)

    def run(self, data: Any = None, rank: int = 0, world_size: int = 1) -> Any:
        from tactool.scale.cluster import convert_rank, read_plan, report_path

        workdir = Path(self.workdir)
        plan = read_plan(workdir)
        if world_size != plan.tasks:
            raise DatasetError(f"{workdir}: the executor runs {world_size} tasks, the plan has {plan.tasks}")
        with self.track_time("task"):
            rep = convert_rank(workdir, plan, rank, self.opts, self.workers, self.cores)
        self.stat_update("logs", value=len(rep["logs"]))
        self.stat_update("episodes", value=rep["episodes"])
        self.stat_update("rejected", value=len(rep["rejected"]))
        for r in rep["rejected"]:
            logger.warning(f"rejected {r['error']}")
        logger.info(f"rank {rank}: {rep['episodes']} episode(s), {rep['frames']} frames, "
                    f"{len(rep['rejected'])} rejected -> {report_path(workdir, rank)}")
        return data


class AggregateShards(PipelineStep):
    """The single task after all others: the shard datasets in rank order -> the final dataset."""

    name = "aggregate the shard datasets"
    type = "tactool"

    def __init__(self, workdir: str, out: str, overwrite: bool = False, executor: str | None = None) -> None:
        super().__init__()
        self.workdir = workdir
        self.out = out
        self.overwrite = overwrite
        self.executor = executor

    def run(self, data: Any = None, rank: int = 0, world_size: int = 1) -> Any:
        from tactool.scale.cluster import aggregate

        with self.track_time("task"):
            res = aggregate(Path(self.workdir), Path(self.out), overwrite=self.overwrite, executor=self.executor)
        self.stat_update("episodes", value=res.episodes)
        logger.info(f"{res.out}: {res.episodes} episode(s), {res.frames} frames, {len(res.rejected)} log(s) "
                    "rejected" + (" (up to date)" if res.up_to_date else f", aggregated in {res.seconds:.1f} s"))
        return data
