"""`tactool validate DATASET`: check a LeRobot v3.0 dataset against lerobot's loader and tactool's contract
(DESIGN section 3, tactool/schemas/), collecting every problem rather than stopping at the first.

Each check is one function over a view of the dataset read once (context.py); the LeRobot checks
(lerobot_checks.py, video_meta.py) apply to any dataset, tactool's (tactool_checks.py) to what tactool wrote. A
check that does not apply (a dataset tactool did not write, lossy tactile video for the gate recomputation) is
listed as skipped with the reason, never as passed. The checks `training.POLICY` (training.py) run only when
asked for: what lerobot-train will refuse about the dataset for that policy.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

from tactool.dataset.reader import is_dataset
from tactool.dataset.schema import CONTACT_GATE
from tactool.errors import DatasetError, one_line
from tactool.validate import lerobot_checks, tactool_checks, training, video_meta
from tactool.validate.context import (
    CHECKS,
    GATE_ONLY,
    NOT_TACTOOL,
    Ctx,
    Problem,
    Progress,
    Report,
    Skipped,
    read,
)
from tactool.validate.tactool_checks import recompute_blocker

__all__ = ["CHECKS", "NOT_TACTOOL", "POLICIES", "Problem", "Report", "Skipped", "validate"]
POLICIES = training.POLICIES
TACTOOL_ONLY = ("profile", "phases", "manifest", "episode_meta")
_RUN = {**lerobot_checks.CHECKS, **video_meta.CHECKS, **tactool_checks.CHECKS}


def validate(root: Path, *, episodes: list[int] | None = None, gate: bool = True, videos: bool = True,
             progress: Progress | None = None, for_training: Sequence[str] = ()) -> Report:
    """Run every check on the dataset at `root` (on `episodes` only, when given) and report what was found;
    with `for_training` (names of POLICIES), also what lerobot-train would refuse for each of those policies.
    Raises DatasetError only when `root` is no LeRobot dataset at all or `episodes` names unknown ones."""
    if not_policies := [p for p in for_training if p not in POLICIES]:
        raise ValueError(f"for_training: {', '.join(not_policies)} not among {', '.join(POLICIES)}")
    started = time.perf_counter()
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if not is_dataset(root):
        raise DatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    report = Report(root)
    ctx = Ctx(root, report, progress)
    if read(ctx):
        if episodes is not None:
            unknown = sorted(set(episodes) - set(ctx.meta_rows))
            if unknown:
                raise DatasetError(f"{root}: no episode {', '.join(map(str, unknown))} "
                                   f"(the dataset has {len(ctx.meta_rows)}: 0..{len(ctx.meta_rows) - 1})")
            ctx.selected = sorted(set(episodes))
        report.tactool, report.episodes = ctx.is_tactool, ctx.selected
        report.frames = int(sum(len(ctx.rows.get(e, ())) for e in ctx.selected))
        run: list[tuple[str, Callable[[Ctx], None]]] = [(name, _RUN[name]) for name in CHECKS]
        run += [(f"training.{p}", partial(training.check, policy=p)) for p in dict.fromkeys(for_training)]
        for name, check in run:
            ctx.check = name
            reason = _not_applicable(ctx, name, gate=gate, videos=videos)
            if reason is not None:
                ctx.skip(reason)
                continue
            try:
                check(ctx)
            except Exception as err:  # untrusted input can trip any reader: report it, run the other checks
                ctx.add("error", f"could not finish the check: {type(err).__name__}: {one_line(str(err))}")
            report.checked.append(name)
    report.seconds = time.perf_counter() - started
    return report


def _not_applicable(ctx: Ctx, name: str, *, gate: bool, videos: bool) -> str | None:
    if name in TACTOOL_ONLY and not ctx.is_tactool:
        return NOT_TACTOOL
    if name == "episode_meta" and ctx.origin_gate:
        return f"{GATE_ONLY}: no per-episode metadata"
    if name in ("videos", "video_meta", "images"):
        kind = "image" if name == "images" else "video"
        return "disabled (--no-videos)" if not videos else None if ctx.keys(kind) else f"no {kind} features"
    if name in ("gate", "gate.recompute", "phases") and CONTACT_GATE not in ctx.features:
        return f"no {CONTACT_GATE} feature"
    return recompute_blocker(ctx, gate) if name == "gate.recompute" else None
