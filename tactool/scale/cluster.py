"""`tactool cluster`: logs sharded over the tasks of datatrove's executors, one shard dataset per task, then
one aggregate into the final dataset.

The work folder holds everything a run needs to be resumed:

    plan.json                 the logs in global order, the settings, the tasks and each task's block of logs
    shards/rank-00000/        task 0's logs as a complete tactool dataset (tactool.convert.convert)
    shards/rank-00000.json    task 0's report (episodes, frames, rejected logs): written last, it marks the shard done
    shards/.rank-00000.tactool-partial/   an interrupted task's finished episodes (its convert --resume reuses them)
    logs/convert/, logs/aggregate/        datatrove's logging folders: completions/, logs/task_*.log, stats/
    logs/slurm/               Slurm's own output files

Task r converts a contiguous block of the logs, so the shards taken in rank order keep the global log order.
A rerun with the same plan skips the ranks datatrove marked complete (and any whose report exists) and
redoes the others; the aggregate refuses while a shard is missing, naming it.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tactool.errors import DatasetError, TactoolError

if TYPE_CHECKING:
    from tactool.convert.options import ConvertOptions

PLAN = "plan.json"
PLAN_VERSION = 1
EXTRA = "scale"  # the optional dependency group that brings datatrove


def require_datatrove() -> None:
    """datatrove is an optional extra; say how to get it rather than fail on an import deep inside."""
    try:
        import datatrove.executor  # noqa: F401
    except ImportError as err:
        raise TactoolError(f"the cluster commands run on datatrove, which is not installed ({err}): "
                           f"pip install 'tactool[{EXTRA}]'") from err


def shard_dir(workdir: Path, rank: int) -> Path:
    return workdir / "shards" / f"rank-{rank:05d}"


def report_path(workdir: Path, rank: int) -> Path:
    return workdir / "shards" / f"rank-{rank:05d}.json"


def logging_dir(workdir: Path, step: str) -> Path:
    return workdir / "logs" / step


@dataclass(frozen=True)
class Plan:
    """What a cluster run converts and how; a rerun must find the same."""

    out: Path
    logs: list[Path]
    blocks: list[tuple[int, int]]  # rank -> [start, end) into logs
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def tasks(self) -> int:
        return len(self.blocks)

    def rank_logs(self, rank: int) -> list[Path]:
        a, b = self.blocks[rank]
        return self.logs[a:b]

    def to_dict(self) -> dict[str, Any]:
        return {"version": PLAN_VERSION, "out": str(self.out), "tasks": self.tasks,
                "logs": [str(p) for p in self.logs], "blocks": [list(b) for b in self.blocks],
                "settings": self.settings}

    @property
    def id(self) -> str:
        """A digest of the plan, recorded in the aggregated dataset's manifest."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def blocks_of(n_logs: int, tasks: int) -> list[tuple[int, int]]:
    """Contiguous blocks whose sizes differ by at most one: rank r gets [r*n/N, (r+1)*n/N)."""
    return [(r * n_logs // tasks, (r + 1) * n_logs // tasks) for r in range(tasks)]


def settings_of(opts: ConvertOptions) -> dict[str, Any]:
    """The settings the episodes depend on (the ones a plain convert's --resume checks)."""
    return opts.settings().to_json()


def make_plan(logs: list[Path], out: Path, tasks: int | None, opts: ConvertOptions) -> Plan:
    if not logs:
        raise TactoolError("no logs to convert")
    n = len(logs) if tasks is None else tasks
    if n < 1:
        raise TactoolError(f"--tasks {n}: must be at least 1")
    n = min(n, len(logs))  # a task with no log would have no shard
    return Plan(out.resolve(), [p.resolve() for p in logs], blocks_of(len(logs), n), settings_of(opts))


def read_plan(workdir: Path) -> Plan:
    path = workdir / PLAN
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise DatasetError(f"{workdir}: not a cluster work folder ({PLAN} is missing)") from err
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read it: {err}") from err
    if d.get("version") != PLAN_VERSION:
        raise DatasetError(f"{path}: plan version {d.get('version')!r}, this tactool reads {PLAN_VERSION}")
    return Plan(Path(d["out"]), [Path(p) for p in d["logs"]], [(int(a), int(b)) for a, b in d["blocks"]],
                d["settings"])


def save_plan(workdir: Path, plan: Plan) -> Plan:
    """Write the plan of a new work folder, or check that a rerun asks for what the folder holds."""
    from tactool.files import jsonable, write_json

    path = workdir / PLAN
    if path.exists():
        old = read_plan(workdir)
        diff = _plan_diff(old.to_dict(), jsonable(plan.to_dict()))
        if diff:
            raise DatasetError(f"{workdir}: this work folder holds a run with other {'; '.join(diff)}; rerun it "
                               "with the same logs and options, or use another --workdir")
        return old
    workdir.mkdir(parents=True, exist_ok=True)
    write_json(path, plan.to_dict())
    return plan


def _plan_diff(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    out = []
    if old["logs"] != new["logs"]:
        added = [p for p in new["logs"] if p not in old["logs"]]
        gone = [p for p in old["logs"] if p not in new["logs"]]
        out.append(f"logs ({len(old['logs'])} then, {len(new['logs'])} now"
                   + (f"; new: {added[0]}" if added else "") + (f"; missing: {gone[0]}" if gone else "")
                   + ("" if added or gone else "; another order") + ")")
    if old["tasks"] != new["tasks"]:
        out.append(f"--tasks ({old['tasks']} then, {new['tasks']} now)")
    if old["out"] != new["out"]:
        out.append(f"--out ({old['out']} then, {new['out']} now)")
    s, t = old["settings"], new["settings"]
    out += [f"{k} ({s.get(k)!r} then, {t.get(k)!r} now)" for k in sorted(s.keys() | t.keys()) if s.get(k) != t.get(k)]
    return out


# --- one task ---------------------------------------------------------------------------------------------------

def convert_rank(workdir: Path, plan: Plan, rank: int, opts: ConvertOptions, workers: int = 1,
                 cores: int | None = None) -> dict[str, Any]:
    """Convert rank's block of logs into its shard dataset and write its report; a done rank is left alone."""
    from tactool.convert import convert
    from tactool.files import write_json

    report = report_path(workdir, rank)
    if report.is_file():
        return dict(json.loads(report.read_text()))
    logs = plan.rank_logs(rank)
    shard = shard_dir(workdir, rank)
    t0 = time.perf_counter()
    if shard.is_dir():  # published, then killed before the report: the shard's manifest says what it holds
        from tactool.dataset import meta

        manifest = meta.require_manifest(shard, "a cluster shard")
        episodes, rejected = len(manifest["sources"]), list(manifest.get("rejected", []))
        frames = int(meta.info(shard)["total_frames"])
    else:
        # --resume: a task killed before (preempted, out of time) left its finished episodes in its staging
        run_opts = replace(opts, resume=True, append=False, workers=workers,
                           writer=replace(opts.writer, overwrite=False, cores=cores))
        res = convert(logs, shard, run_opts)
        episodes, rejected, frames = len(res.episodes), res.rejected, res.frames
    rep = {"rank": rank, "logs": [str(p) for p in logs], "episodes": episodes, "frames": frames,
           "rejected": rejected, "seconds": round(time.perf_counter() - t0, 2)}
    write_json(report, rep)  # last: its presence says the rank is done
    return rep


# --- the aggregate ---------------------------------------------------------------------------------------------

@dataclass
class AggregateResult:
    out: Path
    episodes: int
    frames: int
    rejected: list[dict[str, str]]
    seconds: float
    up_to_date: bool = False  # the dataset was aggregated from this plan already


def rank_state(workdir: Path, plan: Plan, rank: int) -> str:
    """done, partial (an interrupted task left finished episodes) or missing."""
    from tactool.dataset.staging import staging_dir

    if report_path(workdir, rank).is_file():
        return "done"
    if (staging_dir(shard_dir(workdir, rank)) / "shards").is_dir() or shard_dir(workdir, rank).is_dir():
        return "partial"
    return "missing"


def _check_done(workdir: Path, plan: Plan) -> list[dict[str, Any]]:
    """Every rank's report, or a clear refusal naming the shards that are not done."""
    missing = [r for r in range(plan.tasks) if not report_path(workdir, r).is_file()]
    if missing:
        r = missing[0]
        logs = plan.rank_logs(r)
        span = logs[0].name + (f" .. {logs[-1].name}" if len(logs) > 1 else "")
        more = f"; also rank(s) {', '.join(map(str, missing[1:6]))}{' ...' if len(missing) > 6 else ''}" \
            if len(missing) > 1 else ""
        raise DatasetError(f"{workdir}: {len(missing)} of {plan.tasks} shard(s) not done, so nothing was aggregated: "
                           f"rank {r} ({shard_dir(workdir, r)} is missing; its logs: {span}){more}; run the same "
                           "`tactool cluster convert` command again to convert the missing ones")
    reports = [json.loads(report_path(workdir, r).read_text()) for r in range(plan.tasks)]
    for r, rep in enumerate(reports):
        if rep["episodes"] and not (shard_dir(workdir, r) / "meta/info.json").is_file():
            raise DatasetError(f"{shard_dir(workdir, r)}: rank {r} reports {rep['episodes']} episode(s) but its "
                               f"shard dataset is missing; delete {report_path(workdir, r)} and rerun the same "
                               "`tactool cluster convert` command to convert it again")
    return reports


def aggregate(workdir: Path, out: Path | None = None, *, overwrite: bool = False,
              executor: str | None = None) -> AggregateResult:
    """Merge the shard datasets in rank order into `out` (default: the plan's), through a staging folder."""
    from tactool.core.phases import PhaseParams
    from tactool.dataset import assemble as merge
    from tactool.dataset import lerobot_compat, meta
    from tactool.dataset.staging import Staging

    lerobot_compat.quiet_encoders()  # the muxer's chatter while lerobot joins the videos
    t0 = time.perf_counter()
    plan = read_plan(workdir)
    out = (out or plan.out).resolve()
    reports = _check_done(workdir, plan)
    rejected = [r for rep in reports for r in rep["rejected"]]
    ranks = [r for r, rep in enumerate(reports) if rep["episodes"]]
    if not ranks:
        raise DatasetError(f"{workdir}: every log was rejected; nothing to aggregate")
    if out.exists() and not overwrite:
        done = aggregated_from(out, plan)
        if done is not None:
            return AggregateResult(out, done[0], done[1], rejected, time.perf_counter() - t0, up_to_date=True)
        raise DatasetError(f"{out} already exists (use --overwrite to replace it)")
    roots = [shard_dir(workdir, r) for r in ranks]
    records, sources, first = _renumbered(roots)
    manifest = {**first, "created_utc": datetime.now(UTC).isoformat(timespec="seconds"), "sources": sources,
                "rejected": rejected,
                "cluster": {"plan": plan.id, "workdir": str(workdir.resolve()), "tasks": plan.tasks,
                            **({"executor": executor} if executor else {})}}
    phases = meta.phase_params(first, roots[0]) or PhaseParams()
    stage = Staging(out, {"cluster_plan": plan.id, "workdir": str(workdir.resolve())}, resume=True,
                    overwrite=overwrite)
    try:
        if not stage.ready:
            merge.merge(stage.final, None, roots, records, manifest, phases)
            stage.mark_ready()
        stage.publish()
    except BaseException:
        stage.discard_work()
        raise
    frames = sum(int(rep["frames"]) for rep in reports)
    return AggregateResult(out, len(records), frames, rejected, time.perf_counter() - t0)


def aggregated_from(out: Path, plan: Plan) -> tuple[int, int] | None:
    """(episodes, frames) when `out` is this plan's aggregate already."""
    from tactool.dataset import meta

    try:
        manifest = meta.manifest(out) or {}
        info = meta.info(out)
    except DatasetError:
        return None
    if manifest.get("cluster", {}).get("plan") != plan.id:
        return None
    return int(info["total_episodes"]), int(info["total_frames"])


def _renumbered(roots: list[Path]) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, Any]]:
    """The shards' episode records and manifest sources with their indices in the aggregate, and the first
    shard's manifest; shards whose features differ from the first's are refused."""
    from tactool.dataset import assemble as merge
    from tactool.dataset import meta
    from tactool.dataset.schema import EPISODE_META

    records: list[dict[str, Any]] = []
    sources: list[dict[str, Any]] = []
    first: dict[str, Any] = {}
    features: dict[str, Any] | None = None
    for root in roots:
        info = meta.info(root)
        feats = merge.comparable(info["features"])
        if features is None:
            features = feats
        elif feats != features:
            diff = sorted(k for k in feats.keys() | features.keys() if feats.get(k) != features.get(k))
            raise DatasetError(f"{root}: features differ from the first shard's ({', '.join(diff)}): its logs were "
                               "recorded with other streams; convert them into a separate dataset")
        manifest = meta.require_manifest(root, "a cluster shard")
        first = first or manifest
        offset = len(records)
        for i in range(int(info["total_episodes"])):
            rec = meta.episode_record(root, i)
            if rec is None:
                raise DatasetError(f"{root / EPISODE_META.format(index=i)}: missing")
            records.append({**rec, "episode_index": offset + i})
        sources += [{**s, "episode_index": offset + int(s["episode_index"])} for s in manifest["sources"]]
    return records, sources, first

