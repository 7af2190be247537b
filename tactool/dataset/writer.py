"""Episodes -> a LeRobot v3.0 dataset through lerobot's own writer, streaming frames into its video
encoders (with back-pressure, never dropping one) and computing the contact gate from the raw frames.

Each episode is written as its own finished single-episode dataset in the staging folder (staging.py) and
the shards are merged with lerobot's aggregate_datasets at the end (merge.py), so a run killed at any moment
keeps every finished episode and `--resume` picks up from there.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import tactool
from tactool.core.episode import STATE_NAMES, Episode
from tactool.core.gate import REPEAT_RULE, TAXEL_SCALE, Gated, GateParams, gate
from tactool.core.imaging import FIT_TEXT, Fit, fit_frame
from tactool.core.phases import PhaseParams
from tactool.core.roles import is_tactile_key
from tactool.core.state_with import SOURCE_KEY, appended_names, extended
from tactool.dataset import assemble as merge
from tactool.dataset import lerobot_compat
from tactool.dataset import meta as ds_meta
from tactool.dataset.layout import SHARD_META
from tactool.dataset.location import repo_id_of
from tactool.dataset.schema import (
    ACTION,
    CONTACT_DELTA,
    CONTACT_GATE,
    CONTACT_RHO,
    SPACEMOUSE,
    STATE,
    UNKNOWN_ROBOT,
    TactileStorage,
    build_features,
)
from tactool.dataset.settings import ConversionSettings
from tactool.dataset.staging import Staging, cleanup_published, staging_dir
from tactool.errors import DatasetError, TactoolError
from tactool.files import sha256_of, write_json


@dataclass(frozen=True)
class WriterOptions:
    tactile_storage: TactileStorage = "video"
    vcodec: str = "libsvtav1"
    crf: int | None = None  # None: lerobot's default for the codec
    gate: GateParams = field(default_factory=GateParams)
    gate_resize: int | None = None  # None: rho on the raw frames
    gate_calibration: dict[str, Any] | None = None  # where calibrated m, s came from (`tactool gate calibrate`)
    phases: PhaseParams = field(default_factory=PhaseParams)
    overwrite: bool = False
    encoder_threads: int | None = None  # threads per video encoder (None: the cores shared among the videos)
    cores: int | None = None  # cores this writer may use (None: all this process may run on); parallel runs split them
    image_size: tuple[int, int] | None = None  # (H, W) every image view is stored at; None: as recorded
    image_fit: Fit = "pad"
    state_with: tuple[str, ...] = ()  # appended to observation.state: gate, rho, wrench, effort
    repo_id: str | None = None  # the dataset's name for lerobot and the Hub; None: local/<folder>


def available_cores() -> int:
    """Cores this process may run on (a Slurm or container allocation, not the whole machine)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def encoder_config(opts: WriterOptions) -> Any:
    """lerobot's RGB encoder settings with the chosen codec; a bad codec fails here, before any log."""
    from lerobot.configs.video import RGBEncoderConfig, rgb_encoder_defaults

    enc = rgb_encoder_defaults()
    try:
        return RGBEncoderConfig(vcodec=opts.vcodec, pix_fmt=enc.pix_fmt, g=enc.g,
                                crf=enc.crf if opts.crf is None else opts.crf,
                                preset=enc.preset if opts.vcodec == enc.vcodec else None)
    except ValueError as err:
        raise DatasetError(f"--vcodec {opts.vcodec}: {err}") from err


class ShardWriter:
    """Write episodes into finished single-episode shards of a staging folder, with no place in a dataset
    yet. DatasetWriter adds that bookkeeping; the worker processes of `convert --workers` use this alone,
    each on the staging folder their parent owns (Staging.attach)."""

    def __init__(self, out: Path, stage: Staging, options: WriterOptions, settings: ConversionSettings,
                 *, rgb: Any = None) -> None:
        self.out = out
        self.stage = stage
        self.opts = options
        self.settings = settings
        self._rgb = encoder_config(options) if rgb is None else rgb
        self.features: dict[str, Any] | None = None  # an episode whose features differ is refused
        self.action_mode: str | None = None  # as the first episode resolved --action auto
        self.staged: dict[str, dict[str, Any]] = {}  # sha256 -> shard.json of the finished shards
        self._pool = ThreadPoolExecutor(max_workers=1)  # hashing overlaps with encoding

    def _create(self, root: Path, features: dict[str, dict[str, Any]], robot_type: str) -> Any:
        lerobot_compat.quiet_encoders()
        n_videos = sum(1 for f in features.values() if f["dtype"] == "video")
        # All videos encode at once, one encoder each: sharing the cores among them beats every encoder
        # starting a thread per core (measured on 2 cores, 4 videos: 12% less wall time than the codec default).
        cores = self.opts.cores or available_cores()
        threads = self.opts.encoder_threads or max(1, cores // max(1, n_videos))
        cls = lerobot_compat.dataset_class()
        return cls.create(
            repo_id=repo_id_of(self.out, self.opts.repo_id), fps=self.settings.sync.fps, features=features, root=root,
            robot_type=robot_type, use_videos=True, video_backend=lerobot_compat.video_backend(),
            rgb_encoder=self._rgb, streaming_encoding=True, encoder_threads=threads,
            image_writer_threads=4 if self.opts.tactile_storage == "image" else 0,
        )

    def write_shard(self, ep: Episode, frames: Iterator[Gated], on_frame: Callable[[int], None] | None = None,
                    digest: tuple[int, str] | None = None) -> tuple[Path, dict[str, Any]]:
        """Stream one episode's gated frames into a shard of its own; on any error nothing of it remains.
        Returns the shard and its shard.json. `digest` is the log's (size, sha256) when the caller hashed it
        already."""
        rho = np.zeros(ep.length)
        delta = np.zeros((ep.length, sum(1 for k in [*ep.images, *ep.arrays] if is_tactile_key(k))))
        started = time.perf_counter()
        hashed = self._pool.submit(sha256_of, ep.source_path) if digest is None else None  # overlaps encoding
        tmp = self.stage.new_tmp()
        ds: Any = None
        feats: dict[str, dict[str, Any]] = {}
        stored, fit, with_ = self.opts.image_size, self.opts.image_fit, self.opts.state_with
        try:
            for k, gf in enumerate(frames):
                # the gate came from the raw frames; only what is stored is resized
                images = gf.images if stored is None else {
                    key: v if key in ep.arrays else fit_frame(v, stored, fit) for key, v in gf.images.items()}
                if k == 0:
                    feats = self._check_features(ep, images)
                    ds = self._create(tmp, feats, self.robot_type(ep))
                delta[k] = gf.delta
                rho[k] = r = gf.rho
                g = gf.gate
                frame: dict[str, Any] = {k: v.reshape(-1) if k in ep.arrays else v for k, v in images.items()}
                frame[STATE] = ep.state[k] if not with_ else extended(ep.state[k], with_, {
                    CONTACT_GATE: np.array([g], np.float32), CONTACT_RHO: np.array([r], np.float32),
                    **{key: v[k] for key, (v, _) in ep.extras.items()}})
                frame[ACTION] = ep.action[k]
                frame[SPACEMOUSE] = ep.spacemouse[k]
                for key, (values, _) in ep.extras.items():
                    frame[key] = values[k]
                if CONTACT_RHO in feats:
                    frame[CONTACT_DELTA] = delta[k].astype(np.float32)
                    frame[CONTACT_RHO] = np.array([r], dtype=np.float32)
                    frame[CONTACT_GATE] = np.array([g], dtype=np.float32)
                frame["task"] = ep.task
                ds.add_frame(frame)
                if on_frame is not None:
                    on_frame(k + 1)
            if ds is None or lerobot_compat.buffered_frames(ds) != ep.length:
                got = 0 if ds is None else lerobot_compat.buffered_frames(ds)
                raise DatasetError(f"{ep.source_path}: {got} frames read, the grid has {ep.length}")
            ds.save_episode()
            ds.finalize()
            size, sha = hashed.result() if hashed is not None else (digest or (0, ""))
        except BaseException as err:
            if ds is not None:
                _close_quietly(ds)
            shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(err, OSError) and hashed is not None and hashed.done() and hashed.exception():
                raise DatasetError(f"{ep.source_path}: cannot read it for its sha256: {err}") from err
            raise
        record = self._episode_record(ep, rho, delta, time.perf_counter() - started)
        meta = {"sha256": sha, "size_bytes": size, "features": merge.comparable(feats), "record": record,
                "action_mode": ep.meta.get("action_mode")}
        write_json(tmp / SHARD_META, meta)
        shard = self.stage.keep_shard(tmp, sha)
        self.staged[sha] = meta
        return shard, meta

    def robot_type(self, ep: Episode) -> str:
        """--robot-type, else what the log says (its driver), else "unknown"."""
        return self.settings.robot_type or str(ep.meta.get("robot_type") or UNKNOWN_ROBOT)

    def _check_features(self, ep: Episode, fr: dict[str, npt.NDArray[np.uint8]]) -> dict[str, dict[str, Any]]:
        shapes = {k: tuple(int(x) for x in fr[k].shape) for k in ep.images}
        feats = build_features(shapes, ep.action_names, self.opts.tactile_storage,  # type: ignore[arg-type]
                               (*ep.state_names, *self._appended(ep)),
                               {k: names for k, (_, names) in ep.extras.items()},
                               {k: tuple(int(x) for x in v.shape[1:]) for k, (v, _) in ep.arrays.items()})
        have = merge.comparable(feats)
        if self.features is not None and have != self.features:
            diff = sorted({k for k in have.keys() | self.features.keys() if have.get(k) != self.features.get(k)})
            raise DatasetError(f"{ep.source_path}: features differ from the dataset's first episode "
                               f"({', '.join(diff)}); convert it into a separate dataset")
        return feats

    def _appended(self, ep: Episode) -> list[str]:
        """The names --state-with adds to the state; DatasetError naming the log where a value is missing."""
        names_of = {k: names for k, (_, names) in ep.extras.items()}
        has_views = any(is_tactile_key(k) for k in [*ep.images, *ep.arrays])
        for item in self.opts.state_with:
            key = SOURCE_KEY[item]
            if key in (CONTACT_GATE, CONTACT_RHO) and not has_views:
                raise DatasetError(f"{ep.source_path}: --state-with {item}: the log has no tactile view, so no "
                                   "contact gate")
            if key not in (CONTACT_GATE, CONTACT_RHO) and key not in names_of:
                hint = "a wrench topic, or --extras wrench" if item == "wrench" else "--extras effort"
                raise DatasetError(f"{ep.source_path}: --state-with {item}: the episode has no {key} ({hint})")
        return appended_names(self.opts.state_with, names_of)

    def _episode_record(self, ep: Episode, rho: npt.NDArray[np.float64], delta: npt.NDArray[np.float64],
                        seconds: float) -> dict[str, Any]:
        skew = ep.skew_ms
        g = self.opts.gate
        tail = rho[1:] if len(rho) > 1 else rho
        gv = gate(tail, g)  # over t >= 1, as tactool stats and the paper
        return {
            "episode_index": None,  # set when the episode takes its place in the dataset
            "source": {"path": str(ep.source_path), "format": ep.source_format},
            "task": ep.task,
            "length": ep.length,
            "duration_s": ep.length / self.settings.sync.fps,
            "grid_start_ns": int(ep.grid_ns[0]),
            "mapping": ep.mapping,
            "success": ep.meta.get("success"),
            "operator": ep.meta.get("operator"),
            "notes": ep.meta.get("notes", []),
            **({"left_out": ep.meta["left_out"]} if ep.meta.get("left_out") else {}),
            **({"salvaged": ep.meta["salvaged"]} if "salvaged" in ep.meta else {}),
            **({"tactile_arrays": {k: {"topic": ep.mapping_topic(k), "shape": list(v.shape[1:])}
                                   for k, (v, _) in ep.arrays.items()}} if ep.arrays else {}),
            "streams": {p.role: {"topic": p.topic, "msgtype": p.msgtype, "encoding": p.encoding,
                               "stamps": p.stamp_source, "stamps_reason": p.stamp_reason, **p.quality}
                        for p in ep.images.values()},
            "sync": {"skew_ms_mean": float(skew.mean()), "skew_ms_p95": float(np.percentile(skew, 95)),
                     "skew_ms_max": float(skew.max()),
                     "skew_ms": np.round(skew, 3).tolist()},
            "gate": {"rho_median": float(np.median(tail)), "rho_p90": float(np.percentile(tail, 90)),
                     "rho_mean": float(tail.mean()), "gate_mean": float(gv.mean()),
                     "gate_span": float((gv.max() - gv.min()) / (g.g_max - g.g_min))},
            "seconds": round(seconds, 3),
        }


class DatasetWriter(ShardWriter):
    """Write episodes one by one into shards; `close()` merges and publishes them, `abort()` drops the
    unfinished part and keeps finished episodes for --resume.

    `job` holds the conversion's settings beyond the writer's own (mapping, task); a resume must match it.
    With `append`, an existing dataset at `out` is the base the new episodes follow.
    """

    def __init__(self, out: Path, options: WriterOptions, settings: ConversionSettings, *,
                 resume: bool = False, append: bool = False) -> None:
        self.base: Path | None = None
        self.base_manifest: dict[str, Any] = {}
        rgb = encoder_config(options)  # a bad codec fails before anything is written
        finished_earlier = cleanup_published(out)
        if append and out.exists() and not (staging_dir(out) / "READY").exists():
            self.base = out
            self.base_manifest = merge.read_manifest(out)
            merge.check_compatible(out, self.base_manifest, settings)
        elif out.exists() and not (options.overwrite or append):
            why = "the conversion finished, nothing to resume" if resume or finished_earlier else "it is a dataset"
            raise DatasetError(f"{out} already exists ({why}): use --overwrite to replace it, or --append to add "
                               "logs to it")
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Staging(out, {**settings.to_json(), "append": append, "overwrite": options.overwrite},
                        resume=resume, overwrite=options.overwrite)
        super().__init__(out, stage, options, settings, rgb=rgb)
        self.staged = self.stage.staged()
        base_info = ds_meta.info(self.base) if self.base is not None else None
        self.features = merge.comparable(base_info["features"]) if base_info else None
        self.base_episodes = int(base_info["total_episodes"]) if base_info else 0
        self.order: list[Path] = []  # shards in episode order
        self.sources: list[dict[str, Any]] = []
        self.records: list[dict[str, Any]] = []
        self.merge_seconds = 0.0

    def in_base(self, sha: str) -> int | None:
        """Episode index of a log with this hash in the dataset appended to, if it is there."""
        for s in self.base_manifest.get("sources", []) if self.base is not None else []:
            if s.get("sha256") == sha:
                return int(s["episode_index"])
        return None

    def reuse(self, sha: str, path: Path) -> dict[str, Any] | None:
        """The record of a finished shard of this log (from an interrupted run), now in episode order."""
        meta = self.staged.get(sha)
        if meta is None:
            return None
        return self.add(self.stage.shards / sha, meta, path)

    def add(self, shard: Path, meta: dict[str, Any], path: Path) -> dict[str, Any]:
        """Give a finished shard the next place in the dataset (`path`: its log); returns its record."""
        index = self.base_episodes + len(self.order)
        if self.action_mode is None:
            self.action_mode = meta.get("action_mode")
        if self.features is None:
            self.features = meta["features"]
        elif meta["features"] != self.features:
            diff = sorted(k for k in meta["features"].keys() | self.features.keys()
                          if meta["features"].get(k) != self.features.get(k))
            raise DatasetError(f"{path}: features differ from the dataset's first episode "
                               f"({', '.join(diff)}); convert it into a separate dataset")
        record = {**meta["record"], "episode_index": index,
                  "source": {**meta["record"]["source"], "path": str(path)}}
        self.order.append(shard)
        self.records.append(record)
        self.sources.append({"path": str(path), "format": meta["record"]["source"]["format"],
                             "episode_index": index, "mapping": meta["record"]["mapping"],
                             "size_bytes": meta["size_bytes"], "sha256": meta["sha256"]})
        return record

    def close(self, rejected: list[dict[str, str]], extra: dict[str, Any] | None = None) -> Path:
        """Merge the shards (after the dataset appended to), write tactool's sidecars and publish."""
        self._pool.shutdown()
        if not self.order:
            self.abort()
            raise TactoolError("no episode was converted; nothing written")
        if not self.stage.ready:
            t0 = time.perf_counter()
            manifest = self._manifest(rejected, extra or {})
            merge.merge(self.stage.final, self.base, self.order, self.records, manifest, self.opts.phases)
            self.stage.mark_ready()
            self.merge_seconds = time.perf_counter() - t0
        return self.stage.publish()

    def _manifest(self, rejected: list[dict[str, str]], extra: dict[str, Any]) -> dict[str, Any]:
        now = datetime.now(UTC).isoformat(timespec="seconds")
        if self.base is not None:
            old = self.base_manifest
            added = [self.base_episodes, self.base_episodes + len(self.order)]
            history = [*old.get("history", []),
                       {"command": "convert --append", "utc": now, "tactool_version": tactool.__version__,
                        "episodes": added}]
            return {**old, "sources": [*old.get("sources", []), *self.sources],
                    "rejected": [*old.get("rejected", []), *rejected], "history": history, **extra}
        return {
            "tactool_version": tactool.__version__,
            "lerobot_version": lerobot_compat.lerobot_version(),
            "created_utc": now,
            **({"repo_id": self.opts.repo_id} if self.opts.repo_id else {}),  # given, not local/<folder>: the
            # dataset's content must not depend on where it was built (cluster shards, resumed runs)
            "gate": self._gate_section(),
            "sync": self.settings.sync.to_dict(),
            "state_names": (self.features or {}).get(STATE, {}).get("names") or list(STATE_NAMES),
            "action": {"mode": self.action_mode or self.settings.action_mode,
                       "names": (self.features or {}).get(ACTION, {}).get("names")},
            "tactile_storage": self.opts.tactile_storage,
            "video": {"vcodec": self.opts.vcodec, "crf": self.opts.crf},
            **({"images": images_section(self.opts.image_size, self.opts.image_fit)} if self.opts.image_size else {}),
            **({"state_with": list(self.opts.state_with)} if self.opts.state_with else {}),
            "sources": self.sources,
            "rejected": rejected,
            **extra,
        }

    def _gate_section(self) -> dict[str, Any]:
        sec: dict[str, Any] = {
            "params": self.opts.gate.to_dict(), "computed_from": "raw tactile frames at ingest",
            "resolution": "raw" if (n := self.opts.gate_resize) is None else f"{n}x{n}",
            "repeats": REPEAT_RULE, "phases": self.opts.phases.to_dict(),
        }
        taxels = [k for k, v in (self.features or {}).items() if is_tactile_key(k) and v.get("dtype") == "float32"]
        if taxels:  # non-image tactile views: the same formula in the sensor's own units
            sec["array_views"] = {"features": taxels, "scale": TAXEL_SCALE,
                                  "delta": "mean |x_t - x_{t-1}| / scale over the sensor's values"}
        if self.opts.gate_calibration is not None:
            sec["calibration"] = self.opts.gate_calibration
        return sec

    def abort(self) -> None:
        """Drop the unfinished part; finished episodes stay in the staging folder for --resume."""
        self._pool.shutdown(wait=True)
        self.stage.discard_work()

    @property
    def kept(self) -> int:
        """Finished episodes an interrupted run leaves for --resume."""
        return len(self.stage.staged()) if self.stage.root.exists() else 0


def images_section(size: tuple[int, int], fit: Fit) -> dict[str, Any]:
    """The manifest's record of image views stored at one size (`convert --image-size`, `curate resize`)."""
    return {"size": list(size), "fit": fit, "how": FIT_TEXT[fit],
            "gate": "computed from the raw frames at ingest, before resizing"}


def _close_quietly(ds: Any) -> None:
    """Stop a shard's encoders after a failure; the shard is deleted, so errors here do not matter."""
    try:
        ds.clear_episode_buffer()
        ds.finalize()
    except Exception:
        pass
