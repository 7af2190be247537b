"""`tactool curate annotate`: the contact phases as lerobot 0.6 language annotations.

Each run of one phase in an episode becomes one persistent row of style "subtask" (role "assistant", content
the phase's name, timestamp the time of its first frame), in the `language_persistent` column that lerobot's
annotation pipeline (lerobot-annotate) writes: every frame of an episode carries the episode's whole list,
and `lerobot.datasets.language_render.active_at(t, persistent=..., style="subtask")` gives the phase at t.
The rows go through that pipeline's own writer (LanguageColumnsWriter, which also adds an empty
`language_events` column), info.json gets the two features of `language_feature_info()`, and the data files
are given back the parquet schema lerobot's features declare.

Subtask rows a previous run wrote are replaced; any other language annotation stops the run, because
lerobot's writer rewrites both columns and would drop it.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import tactool
from tactool.core.phases import PHASE_NAMES, PhaseParams
from tactool.curate.source import Source, load
from tactool.dataset import phasefile
from tactool.dataset.assemble import restore_data_schema
from tactool.dataset.layout import INFO
from tactool.dataset.publish import building, check_target, copy_tree
from tactool.dataset.reader import data_files, read_columns
from tactool.dataset.schema import MANIFEST
from tactool.errors import DatasetError
from tactool.files import write_json

STYLE = "subtask"
ROLE = "assistant"  # what lerobot's plan module gives its subtask rows
# lerobot-annotate's default name for its per-episode JSONL rows (AnnotationPipelineConfig.resolved_staging_dir);
# made inside the staging folder and removed before publishing
ROWS_DIR = ".annotate_staging"
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Subtask:
    content: str
    timestamp: float  # seconds, the segment's first frame's timestamp as the data file holds it
    frame: int


@dataclass
class AnnotateResult:
    source: Path
    out: Path
    backup: Path | None
    phases: str  # "stored" (meta/tactool/phases.parquet) or "computed" from the gate column
    episodes: dict[int, list[Subtask]] = field(default_factory=dict)

    @property
    def rows(self) -> int:
        return sum(len(v) for v in self.episodes.values())


def subtasks(phase: npt.ArrayLike, timestamps: npt.ArrayLike) -> list[Subtask]:
    """One subtask per run of equal phase codes of one episode's frames (in frame order)."""
    p = np.asarray(phase).reshape(-1)
    ts = np.asarray(timestamps).reshape(-1)
    if len(p) != len(ts):
        raise ValueError(f"{len(p)} phases for {len(ts)} timestamps")
    if not len(p):
        return []
    starts = np.flatnonzero(np.concatenate(([True], p[1:] != p[:-1])))
    return [Subtask(PHASE_NAMES[int(p[s])], float(ts[s]), int(s)) for s in starts]


def language_rows(items: Sequence[Subtask]) -> list[dict[str, Any]]:
    """The rows lerobot's pipeline stages for its writer (the fields of its plan module's subtask rows)."""
    return [{"role": ROLE, "content": s.content, "style": STYLE, "timestamp": s.timestamp, "tool_calls": None}
            for s in items]


def episode_subtasks(src: Source) -> tuple[dict[int, list[Subtask]], PhaseParams, str]:
    """Subtasks of every episode from the dataset's phases (the sidecar, or computed from the gate with the
    thresholds the manifest records), timed by the data files' timestamps; with the thresholds and the origin."""
    ph, params, origin = phasefile.load(src.root, src.phase_params())
    cols = read_columns(src.root, ["timestamp"])
    a = np.lexsort((cols["frame_index"], cols["episode_index"]))
    b = np.lexsort((ph["frame_index"], ph["episode_index"]))
    if len(a) != len(b) or not (np.array_equal(cols["episode_index"][a], ph["episode_index"][b])
                                and np.array_equal(cols["frame_index"][a], ph["frame_index"][b])):
        raise DatasetError(f"{src.root}: the phases do not cover the data's frames one for one "
                           "(`tactool gate` recomputes them)")
    ep, ts, phase = cols["episode_index"][a], cols["timestamp"][a].reshape(-1), ph["phase"][b]
    return {int(e): subtasks(phase[ep == e], ts[ep == e]) for e in np.unique(ep)}, params, origin


def _check_existing(src: Source) -> None:
    """Refuse language rows this command did not write: lerobot's writer would drop them."""
    import pyarrow.parquet as pq
    from lerobot.datasets.language import LANGUAGE_COLUMNS, LANGUAGE_EVENTS

    for f in data_files(src.root):
        have = [c for c in LANGUAGE_COLUMNS if c in pq.ParquetFile(f).schema_arrow.names]
        if not have:
            continue
        t = pq.read_table(f, columns=[*have, "episode_index"])
        for col in have:
            for i, rows in enumerate(t.column(col).to_pylist()):
                others = [r for r in rows or [] if col == LANGUAGE_EVENTS or r.get("style") != STYLE
                          or r.get("content") not in PHASE_NAMES]
                if others:
                    e = t.column("episode_index")[i].as_py()
                    raise DatasetError(f"{f}: episode {e}: {col} holds annotations other than contact phases "
                                       f"(style {others[0].get('style')!r}); annotating would replace them")


def _write_language(root: Path, info: dict[str, Any], episodes: dict[int, list[Subtask]]) -> None:
    """lerobot-annotate's last two steps on the dataset at `root` (whose info.json is `info` before them): its
    writer, then info.json's features."""
    from lerobot.annotations.steerable_pipeline.reader import iter_episodes
    from lerobot.annotations.steerable_pipeline.staging import EpisodeStaging
    from lerobot.annotations.steerable_pipeline.writer import LanguageColumnsWriter
    from lerobot.datasets.language import language_feature_info

    rows_dir = root / ROWS_DIR
    for e, items in episodes.items():
        EpisodeStaging(rows_dir, e).write("plan", language_rows(items))  # the module that emits subtasks
    LanguageColumnsWriter().write_all(list(iter_episodes(root)), rows_dir, root)
    shutil.rmtree(rows_dir)
    lang = {k: {**v, "shape": list(v["shape"])} for k, v in language_feature_info().items()}
    features = {**info["features"], **lang}  # appended after lerobot's index columns, as lerobot-annotate does
    write_json(root / INFO, {**info, "features": features}, "lerobot")
    # lerobot's writer lets pyarrow infer the new columns' types and drops the `huggingface` schema metadata;
    # cast back to the types the features declare (timestamp float32, camera string, tool_calls json)
    restore_data_schema(root)


def annotate_dataset(root: Path, out: Path | None, *, in_place: bool = False, overwrite: bool = False,
                     progress: Progress | None = None) -> AnnotateResult:
    """Write `root` with its contact phases as language annotations to `out` (or in place, keeping a backup)."""
    say = progress or (lambda _msg: None)
    src = load(root)
    target = check_target(src.root, out, in_place=in_place, overwrite=overwrite)
    _check_existing(src)
    say("phases")
    episodes, params, origin = episode_subtasks(src)
    entry = {"command": "curate annotate", "utc": datetime.now(UTC).isoformat(timespec="seconds"),
             "tactool_version": tactool.__version__,
             "annotations": {"column": "language_persistent", "style": STYLE, "rows": sum(map(len, episodes.values())),
                             "phases": origin, "phase_params": params.to_dict()}}
    # the manifest schema's provenance ops are the curate steps that move episodes; this one goes in history
    manifest = {**src.manifest, "history": [*src.manifest.get("history", []), entry]}
    with building(target, "curate", "the annotated dataset", in_place=in_place) as pub:
        copy_tree(src.root, pub.staging, {INFO, MANIFEST})
        say("language columns")
        _write_language(pub.staging, src.info, episodes)
        write_json(pub.staging / MANIFEST, manifest)
    return AnnotateResult(src.root, target, pub.backup, origin, episodes)
