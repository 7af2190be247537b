"""`tactool curate label`: set success labels, tasks or notes of episodes, from the command line or a CSV.

Success labels and notes live in tactool's per-episode records only. A task is lerobot's: a changed task
goes into meta/tasks.parquet, the episodes' task_index column, meta/episodes' tasks and its task_index
stats, and tactool's record, all together (lerobot's dataset_tools.modify_tasks does the same through pandas,
in place and without the parquet schema lerobot writes, so it is not used).
"""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tactool.curate import provenance, rebuild
from tactool.curate.source import Source, load
from tactool.errors import DatasetError

LABELS = {"success": True, "failure": False, "unlabeled": None}
_TRUE = {"true", "1", "yes", "y", "success", "succeeded", "ok"}
_FALSE = {"false", "0", "no", "n", "failure", "failed", "fail"}
_NONE = {"none", "null", "unlabeled", "unknown", "?"}
CSV_COLUMNS = ("episode", "success", "task", "notes")


@dataclass(frozen=True)
class Change:
    episode: int
    success: str | None = None  # one of LABELS; None: unchanged
    task: str | None = None
    note: str | None = None  # appended to the episode's notes


@dataclass
class LabelRow:
    episode: int
    success: bool | None
    task: str
    notes: list[str]
    changed: list[str]


@dataclass
class LabelResult:
    source: Path
    rows: list[LabelRow]
    written: rebuild.Result


def read_csv(path: Path) -> list[Change]:
    """Rows episode,success,task,notes (header required; empty cells change nothing)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            fields = [c.strip() for c in reader.fieldnames or []]
            rows = list(reader)
    except (OSError, csv.Error, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: cannot read the CSV: {err}") from err
    if "episode" not in fields:
        raise DatasetError(f"{path}: no 'episode' column (columns: {', '.join(CSV_COLUMNS)})")
    extra = [c for c in fields if c not in CSV_COLUMNS]
    if extra:
        raise DatasetError(f"{path}: unknown column {extra[0]!r} (columns: {', '.join(CSV_COLUMNS)})")
    out = []
    for line, row in enumerate(rows, start=2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        try:
            e = int(row["episode"])
        except ValueError as err:
            raise DatasetError(f"{path}: line {line}: episode {row['episode']!r} is not an index") from err
        out.append(Change(e, _success(row.get("success", ""), path, line), row.get("task") or None,
                          row.get("notes") or None))
    return out


def _success(text: str, path: Path, line: int) -> str | None:
    t = text.casefold()
    if not t:
        return None
    if t in _TRUE:
        return "success"
    if t in _FALSE:
        return "failure"
    if t in _NONE:
        return "unlabeled"
    raise DatasetError(f"{path}: line {line}: success {text!r} is not true/false/unlabeled")


def _records(src: Source, changes: list[Change]) -> tuple[dict[int, dict[str, Any]], dict[int, str]]:
    records: dict[int, dict[str, Any]] = {}
    tasks: dict[int, str] = {}
    for c in changes:
        if not 0 <= c.episode < src.n:
            raise DatasetError(f"{src.root}: episode {c.episode} does not exist (episodes 0..{src.n - 1})")
        rec = src.meta_of(c.episode, "labelling")
        fields = records.setdefault(c.episode, {})
        if c.success is not None:
            if c.success not in LABELS:
                raise DatasetError(f"success label {c.success!r} is not one of {', '.join(LABELS)}")
            fields["success"] = LABELS[c.success]
        if c.note:
            fields["notes"] = [*fields.get("notes", list(rec.get("notes") or [])), c.note]
        if c.task is not None:
            if not c.task.strip():
                raise DatasetError(f"{src.root}: episode {c.episode}: the task cannot be empty")
            tasks[c.episode] = c.task
            fields["task"] = c.task
    return {e: f for e, f in records.items() if f}, tasks


def label_dataset(root: Path, out: Path | None, changes: list[Change], *, in_place: bool = False,
                  overwrite: bool = False, progress: rebuild.Progress | None = None) -> LabelResult:
    src = load(root)
    if not changes:
        raise DatasetError(f"{src.root}: nothing to label (give --episode with --success/--failure/--unlabeled, "
                           "--task or --note, or --csv)")
    records, tasks = _records(src, changes)
    if not records:
        raise DatasetError(f"{src.root}: the changes set nothing")
    step = provenance.entry("label", {"changes": [{k: v for k, v in asdict(c).items() if v is not None}
                                                  for c in changes]},
                            [provenance.dataset_ref(src.root, src.info, src.manifest)])
    new_tasks = {e: t for e, t in tasks.items() if t != src.task(e)}
    if new_tasks:
        plan = rebuild.Plan([rebuild.Keep(e) for e in range(src.n)], tasks=new_tasks, records=records)
        res = rebuild.build(src, out, plan, step, in_place=in_place, overwrite=overwrite, progress=progress)
    else:
        res = rebuild.relabel(src, out, step, records=records, in_place=in_place, overwrite=overwrite)
    rows = []
    for e in sorted(records):
        rec = {**src.meta[e], **records[e]}
        rows.append(LabelRow(e, rec.get("success"), str(rec.get("task", src.task(e))), list(rec.get("notes") or []),
                             sorted(records[e])))
    return LabelResult(src.root, rows, res)
