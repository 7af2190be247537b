"""`tactool curate filter`: keep the episodes that pass every criterion; each dropped one says why."""

from __future__ import annotations

import difflib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tactool.core.roles import ALL_ROLES
from tactool.curate import provenance, rebuild
from tactool.curate.source import Source, gate_by_episode, load, parse_episodes, present_streams, sync_quality
from tactool.errors import DatasetError

SUCCESS_LABELS = ("success", "failure", "unlabeled")


@dataclass(frozen=True)
class Criteria:
    min_frames: int | None = None
    max_frames: int | None = None
    min_seconds: float | None = None
    max_seconds: float | None = None
    min_sync_quality: float | None = None  # share of frames with every image stream within the sync tolerance
    require: tuple[str, ...] = ()  # roles the episode's log must have had
    contact: bool | None = None  # True: keep episodes with contact (any gate >= the phase threshold `on`)
    success: tuple[str, ...] = ()  # keep episodes labelled any of these (SUCCESS_LABELS); empty: any
    tasks: tuple[str, ...] = ()  # keep episodes with one of these tasks; empty: any
    episodes: str | None = None  # keep only these ("0,3,7", "2:5")
    drop: str | None = None  # drop these

    def to_args(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()
                if v not in (None, ())}


@dataclass
class Row:
    episode: int
    task: str
    frames: int
    seconds: float
    sync_quality: float | None
    contact_frames: int | None
    success: bool | None
    reasons: list[str] = field(default_factory=list)

    @property
    def keep(self) -> bool:
        return not self.reasons


@dataclass
class FilterResult:
    source: Path
    rows: list[Row]
    written: rebuild.Result | None  # None for a dry run

    @property
    def kept(self) -> list[int]:
        return [r.episode for r in self.rows if r.keep]


def evaluate(src: Source, c: Criteria) -> list[Row]:
    """Every episode with the facts the criteria use and the reasons (if any) it is dropped."""
    _check(src, c)
    gates = gate_by_episode(src) if c.contact is not None else {}
    on = src.phase_params().on
    only = set(parse_episodes(c.episodes, src.n, src.root, "--episodes")) if c.episodes else None
    drop = set(parse_episodes(c.drop, src.n, src.root, "--drop")) if c.drop else set()
    wanted_tasks = {t.strip().casefold() for t in c.tasks}
    rows = []
    for e in range(src.n):
        n = src.length(e)
        rec = src.meta.get(e)
        r = Row(e, src.task(e), n, n / src.fps, None if rec is None else sync_quality(rec, n),
                int((gates[e] >= on).sum()) if e in gates else None, None if rec is None else rec.get("success"))
        why = r.reasons
        if only is not None and e not in only:
            why.append("not in --episodes")
        if e in drop:
            why.append("in --drop")
        if c.min_frames is not None and n < c.min_frames:
            why.append(f"{n} frames < {c.min_frames}")
        if c.max_frames is not None and n > c.max_frames:
            why.append(f"{n} frames > {c.max_frames}")
        if c.min_seconds is not None and r.seconds < c.min_seconds:
            why.append(f"{r.seconds:.2f} s < {c.min_seconds:g} s")
        if c.max_seconds is not None and r.seconds > c.max_seconds:
            why.append(f"{r.seconds:.2f} s > {c.max_seconds:g} s")
        if c.min_sync_quality is not None:
            q = sync_quality(src.meta_of(e, "--min-sync-quality"), n)
            if q < c.min_sync_quality:
                why.append(f"sync quality {q:.3f} < {c.min_sync_quality:g}")
        if c.require:
            have = present_streams(src.meta_of(e, "--require"))
            missing = [s for s in c.require if s not in have]
            if missing:
                why.append(f"no {', '.join(missing)} stream")
        if c.contact is not None:
            if e not in gates:
                raise DatasetError(f"{src.root}: --contact/--no-contact need observation.contact.gate "
                                   "(run `tactool gate`)")
            if c.contact and not r.contact_frames:
                why.append(f"no contact (gate never reaches {on:g})")
            if not c.contact and r.contact_frames:
                why.append(f"contact in {r.contact_frames} frames")
        if c.success:
            label = src.meta_of(e, "--success/--failure/--unlabeled").get("success")
            name = "unlabeled" if label is None else ("success" if label else "failure")
            if name not in c.success:
                why.append(f"{name}")
        if wanted_tasks and r.task.strip().casefold() not in wanted_tasks:
            why.append("other task")
        rows.append(r)
    return rows


def _check(src: Source, c: Criteria) -> None:
    known = sorted(set(ALL_ROLES).union(*(present_streams(rec) for rec in src.meta.values())))
    for name in c.require:  # a standard role, or a stream some episode has (a camera's name, tactile_<name>)
        if name not in known:
            near = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {near[0]}?)" if near else ""
            raise DatasetError(f"--require {name!r} is not a stream role{hint}; roles: {', '.join(known)}")
    bad = [s for s in c.success if s not in SUCCESS_LABELS]
    if bad:
        raise DatasetError(f"success label {bad[0]!r} is not one of {', '.join(SUCCESS_LABELS)}")
    if c.tasks:
        have = {src.task(e).strip().casefold(): src.task(e) for e in range(src.n)}
        unknown = [t for t in c.tasks if t.strip().casefold() not in have]
        if unknown:
            raise DatasetError(f"{src.root}: no episode has the task {unknown[0]!r}; tasks: "
                               + "; ".join(sorted(set(have.values()))))
    for lo, hi, what in ((c.min_frames, c.max_frames, "frames"), (c.min_seconds, c.max_seconds, "seconds")):
        if lo is not None and hi is not None and lo > hi:
            raise DatasetError(f"--min-{what} {lo} is above --max-{what} {hi}")


def filter_dataset(root: Path, out: Path | None, c: Criteria, *, dry_run: bool = False, in_place: bool = False,
                   overwrite: bool = False, compact: bool = False,
                   progress: rebuild.Progress | None = None) -> FilterResult:
    src = load(root)
    rows = evaluate(src, c)
    if dry_run:
        return FilterResult(src.root, rows, None)
    kept = [r.episode for r in rows if r.keep]
    if not kept:
        raise DatasetError(f"{src.root}: every episode would be dropped; nothing written")
    dropped = {r.episode: "; ".join(r.reasons) for r in rows if not r.keep}
    args = {**c.to_args(), **({"compact": True} if compact else {})}
    step = provenance.entry("filter", args, [provenance.dataset_ref(src.root, src.info, src.manifest)],
                            {"kept": kept, "dropped": {str(e): why for e, why in dropped.items()}})
    plan = rebuild.Plan([rebuild.Keep(e) for e in kept], compact=compact)
    res = rebuild.build(src, out, plan, step, in_place=in_place, overwrite=overwrite, progress=progress)
    return FilterResult(src.root, rows, res)
