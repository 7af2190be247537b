"""`convert --dry-run`: what a conversion would do with each log (its streams, the dataset features they
become, the mapping, what would be left out or rejected) from the logs' indexes alone, writing nothing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tactool.convert.options import ConvertOptions
from tactool.errors import TactoolError


def plan_log(path: Path, opts: ConvertOptions, mapping_file: dict[str, Any] | None) -> dict[str, Any]:
    """One log's plan; a log that cannot be opened or mapped gets `error` (it would be rejected). Message
    payloads are not decoded, so a corrupt message deeper in the log is found only by the conversion."""
    from tactool import mapping as mapping_mod
    from tactool.logjob import DEFAULT_TASK, log_task
    from tactool.sources import detect_format, open_log

    plan: dict[str, Any] = {"path": str(path)}
    try:
        plan["format"] = detect_format(path)
        with open_log(path) as src:
            topics = src.topics()
            mp = mapping_mod.resolve(topics, path, mapping_file)
            task = opts.task or mp.task or log_task(src) or DEFAULT_TASK
    except TactoolError as err:
        return {**plan, "error": str(err)}
    starts = [t.start_ns for t in topics if t.start_ns is not None]
    ends = [t.end_ns for t in topics if t.end_ns is not None]
    seconds = (max(ends) - min(starts)) / 1e9 if starts and ends else 0.0
    return {
        **plan, "task": task, "duration_s": round(seconds, 3),
        "frames_about": int(seconds * opts.sync.fps) + 1 if seconds else 0,
        "features": {key: topic for key, topic in mp.images.items()},
        "streams": {role: topic for role, topic in mp.lowdim.items()},
        **({"arms": mp.arms} if mp.arms else {}),
        "mapping": mp.to_dict(),
        "left_out": mapping_mod.left_out(topics, mp, mapping_mod.TASK_TOPICS),
    }


def dry_run(logs: list[Path], out: Path, opts: ConvertOptions) -> dict[str, Any]:
    """Every log's plan, and what would happen to `out`."""
    from tactool.mapping import load_mapping_file

    mf = load_mapping_file(opts.mapping_file) if opts.mapping_file else None
    plans = [plan_log(p, opts, mf) for p in logs]
    if not out.exists():
        target = "would be created"
    elif opts.append:
        target = "exists: the logs not yet in it would be appended"
    elif opts.writer.overwrite:
        target = "exists: would be replaced (--overwrite)"
    else:
        target = "exists: refused without --overwrite or --append"
    w = opts.writer
    return {
        "out": str(out), "target": target,
        "settings": {"fps": opts.sync.fps, "action": opts.action_mode, "tactile_storage": w.tactile_storage,
                     "vcodec": w.vcodec, "image_size": list(w.image_size) if w.image_size else None,
                     "image_fit": w.image_fit if w.image_size else None, "state_with": list(w.state_with),
                     "extras": list(opts.extras), "robot_type": opts.robot_type},
        "logs": plans,
        "would_convert": sum(1 for p in plans if "error" not in p),
        "would_reject": sum(1 for p in plans if "error" in p),
    }
