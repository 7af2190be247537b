"""What every check shares: the report it adds to, and the dataset read once (info.json, meta/episodes with
its stats columns, the low-dimensional data columns, the manifest)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tactool.core.roles import tactile_keys
from tactool.dataset.reader import data_files
from tactool.dataset.schema import MANIFEST, TACTOOL_META
from tactool.errors import DatasetError, one_line

Level = Literal["error", "warning"]
Progress = Callable[[str, int, int], None]  # (check, done, total)
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

CHECKS = ("load", "features", "profile", "rows", "videos", "video_meta", "images", "finite", "stats", "gate",
          "gate.recompute", "phases", "manifest", "episode_meta")
NOT_TACTOOL = f"not written by tactool: no {MANIFEST}"
GATE_ONLY = "written by `tactool gate` on a dataset tactool did not convert (manifest origin gate)"
INFO = "meta/info.json"
FLOATS = ("float32", "float64")
ARROW = {"float32": "float", "float64": "double", "int64": "int64", "int32": "int32", "bool": "bool"}
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass(frozen=True)
class Problem:
    level: Level
    check: str
    message: str  # names the file, episode, frame and key where they apply
    file: str | None = None  # relative to the dataset root
    episode: int | None = None
    frame: int | None = None
    key: str | None = None


@dataclass(frozen=True)
class Skipped:
    check: str
    reason: str


@dataclass
class Report:
    root: Path
    tactool: bool = False
    episodes: list[int] = field(default_factory=list)
    frames: int = 0
    problems: list[Problem] = field(default_factory=list)
    checked: list[str] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)  # checks, or parts of checks, that did not run
    seconds: float = 0.0

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.level == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.level == "warning"]

    def ok(self, strict: bool = False) -> bool:
        return not self.errors and not (strict and self.warnings)

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": str(self.root), "tactool": self.tactool, "episodes": self.episodes, "frames": self.frames,
                "errors": len(self.errors), "warnings": len(self.warnings), "checked": self.checked,
                "skipped": [asdict(s) for s in self.skipped], "problems": [asdict(p) for p in self.problems],
                "seconds": round(self.seconds, 3)}


class Ctx:
    """The dataset as the checks see it, read once; `add` and `skip` collect the outcome of the current check."""

    def __init__(self, root: Path, report: Report, progress: Progress | None) -> None:
        self.root, self.report, self.progress = root, report, progress
        self.check = "load"
        self.info: dict[str, Any] = {}
        self.features: dict[str, dict[str, Any]] = {}
        self.fps = 0.0
        self.meta_rows: dict[int, dict[str, Any]] = {}  # meta/episodes by episode, with its stats columns
        self.selected: list[int] = []
        self.files: list[Path] = []
        self.schemas: list[Any] = []  # arrow schema of each data file (None: unreadable)
        self.cols: dict[str, F64] = {}  # low-dim columns as (N, n) floats; INDEX_COLUMNS as (N,)
        self.file_of: I64 = np.zeros(0, dtype=np.int64)  # row -> index into files
        self.rows: dict[int, I64] = {}  # episode -> its row positions, in stored order
        self.manifest: dict[str, Any] | None = None
        self.manifest_error: str | None = None
        self.nonfinite: set[str] = set()  # float features holding NaN/inf (finite reports them, stats skips them)

    def add(self, level: Level, message: str, *, file: str | None = None, episode: int | None = None,
            frame: int | None = None, key: str | None = None) -> None:
        where = [file] if file else []
        if episode is not None:
            where.append(f"episode {episode}" + (f", frame {frame}" if frame is not None else ""))
        if key is not None:
            where.append(key)
        text = f"{', '.join(where)}: {message}" if where else message
        self.report.problems.append(Problem(level, self.check, text, file, episode, frame, key))

    def skip(self, reason: str, check: str | None = None) -> None:
        self.report.skipped.append(Skipped(check or self.check, reason))

    def tick(self, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(self.check, done, total)

    @property
    def full(self) -> bool:
        return self.selected == sorted(self.meta_rows)

    def rel(self, path: Path) -> str:
        return path.relative_to(self.root).as_posix() if path.is_relative_to(self.root) else str(path)

    def keys(self, *dtypes: str) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in dtypes]

    def data_file(self, ep: int) -> str:
        m = self.meta_rows[ep]
        try:
            return str(self.info["data_path"]).format(chunk_index=int(m["data/chunk_index"]),
                                                      file_index=int(m["data/file_index"]))
        except (KeyError, TypeError, ValueError):
            return "data"

    def column(self, key: str, ep: int) -> F64 | None:
        col = self.cols.get(key)
        return None if col is None or ep not in self.rows else col[self.rows[ep]]

    @property
    def is_tactool(self) -> bool:
        return self.manifest is not None or self.manifest_error is not None or (self.root / TACTOOL_META).is_dir()

    @property
    def origin_gate(self) -> bool:
        return (self.manifest or {}).get("origin") == "gate"

    @property
    def gate_section(self) -> dict[str, Any]:
        sec = (self.manifest or {}).get("gate")
        return sec if isinstance(sec, dict) else {}

    def gate_params(self) -> Any:
        from tactool.core.gate import GateParams

        p = self.gate_section.get("params")
        try:
            return GateParams.from_dict(p) if isinstance(p, dict) else None
        except (TypeError, ValueError):
            return None  # the manifest check reports the bad section

    def tactile_keys(self) -> list[str]:
        """The tactile views the gate was computed from: the gate section's, else the dataset's tactile
        features."""
        sec = self.gate_section.get("features")
        if isinstance(sec, dict) and sec:
            return [str(v) for v in sec.values()]
        return tactile_keys(self.features)


def read(ctx: Ctx) -> bool:
    """Read what the checks share; False (the problem recorded) when info.json itself is unusable."""
    import pyarrow.parquet as pq

    try:
        ctx.info = json.loads((ctx.root / INFO).read_text())
        ctx.features, ctx.fps = dict(ctx.info["features"]), float(ctx.info["fps"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        ctx.add("error", f"unreadable LeRobot info: {type(err).__name__}: {one_line(str(err))}", file=INFO)
        for name in CHECKS[1:]:
            ctx.skip(f"{INFO} is unreadable", name)
        return False
    try:
        for f in sorted((ctx.root / "meta" / "episodes").rglob("*.parquet")):
            ctx.meta_rows.update({int(r["episode_index"]): r for r in pq.read_table(f).to_pylist()})
        if not ctx.meta_rows:
            ctx.add("error", "no episodes (meta/episodes/*.parquet missing or empty)", file="meta/episodes")
    except Exception as err:
        ctx.add("error", f"unreadable: {type(err).__name__}: {one_line(str(err))}", file="meta/episodes")
    ctx.selected = sorted(ctx.meta_rows)
    _read_columns(ctx)
    if (ctx.root / MANIFEST).is_file():
        try:
            ctx.manifest = json.loads((ctx.root / MANIFEST).read_text())
            if not isinstance(ctx.manifest, dict):
                ctx.manifest, ctx.manifest_error = None, "not a JSON object"
        except (OSError, ValueError) as err:
            ctx.manifest_error = one_line(str(err))
    return True


def _read_columns(ctx: Ctx) -> None:
    """The low-dim columns of every data file, concatenated in stored order. A column some file lacks or
    cannot convert is left out (the features check names the file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        ctx.files = data_files(ctx.root)
    except DatasetError:
        ctx.add("error", "no data files", file="data")
        return
    lowdim = [k for k, f in ctx.features.items() if f.get("dtype") in ARROW]
    parts: dict[str, list[F64]] = {k: [] for k in lowdim}
    dropped: set[str] = set()
    owner: list[I64] = []
    for i, f in enumerate(ctx.files):
        try:
            schema = pq.read_schema(f)
            table = pq.read_table(f, columns=[k for k in lowdim if k in schema.names])
        except Exception as err:
            ctx.add("error", f"unreadable parquet: {one_line(str(err))}", file=ctx.rel(f))
            ctx.schemas.append(None)
            continue
        ctx.schemas.append(schema)
        owner.append(np.full(table.num_rows, i, dtype=np.int64))
        for k in (k for k in lowdim if k not in dropped):
            try:
                arr = table.column(k).combine_chunks()
                if pa.types.is_fixed_size_list(arr.type):
                    x = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), float).reshape(len(arr), -1)
                elif pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
                    x = np.asarray(arr.to_pylist(), dtype=float).reshape(len(arr), -1)
                else:
                    x = np.asarray(arr.to_numpy(zero_copy_only=False), dtype=float).reshape(-1, 1)
                parts[k].append(x)
            except (KeyError, ValueError, TypeError, pa.ArrowException):
                dropped.add(k)
    if not owner:
        return
    ctx.file_of = np.concatenate(owner)
    ctx.cols = {k: np.concatenate(v) for k, v in parts.items()
                if k not in dropped and len({x.shape[1] for x in v}) == 1}
    ctx.cols.update({k: ctx.cols[k][:, 0] for k in INDEX_COLUMNS if k in ctx.cols})
    if "episode_index" in ctx.cols:
        ei = ctx.cols["episode_index"].astype(np.int64)
        order = np.argsort(ei, kind="stable")
        for chunk in np.split(order, np.flatnonzero(np.diff(ei[order])) + 1):
            if chunk.size:
                ctx.rows[int(ei[chunk[0]])] = chunk
