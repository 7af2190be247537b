"""Episodes -> a LeRobot v3.0 dataset through lerobot's own writer, streaming frames into its video
encoders (with back-pressure, never dropping one) and computing the contact gate from the raw frames.

The dataset is built in a hidden staging folder beside the target and moved into place only when it is
complete, so a failed or interrupted run never leaves a half-written dataset where one is expected.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import tactool
from tactool.dataset import lerobot_compat
from tactool.dataset import phases as phases_io
from tactool.dataset.schema import (
    ACTION,
    CONTACT_DELTA,
    CONTACT_GATE,
    CONTACT_RHO,
    EPISODE_META,
    MANIFEST,
    PHASES,
    ROBOT_TYPE,
    SPACEMOUSE,
    STATE,
    TactileStorage,
    build_features,
)
from tactool.episode import STATE_NAMES, Episode
from tactool.errors import DatasetError, TactoolError
from tactool.gate import GateParams, GateState, gate
from tactool.phases import PhaseParams, compute
from tactool.roles import FEATURE_KEY, FPS, IMAGE_ROLES
from tactool.sync import SyncSettings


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


def sha256_of(path: Path) -> tuple[int, str]:
    """(size, sha256) of a file, or of a bag folder's files in name order."""
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    size = 0
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with f.open("rb") as fh:
            while chunk := fh.read(1 << 22):
                h.update(chunk)
                size += len(chunk)
    return size, h.hexdigest()


def jsonable(x: Any) -> Any:
    """numpy arrays/scalars and paths -> plain JSON values, recursively."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(jsonable(obj), indent=1, allow_nan=False) + "\n")
    tmp.replace(path)


class DatasetWriter:
    """Write episodes one by one; `close()` publishes the dataset, `abort()` throws it away."""

    def __init__(self, out: Path, options: WriterOptions, sync: SyncSettings, action_mode: str) -> None:
        self.out = out
        self.opts = options
        self.sync = sync
        self.action_mode = action_mode
        if out.exists() and not options.overwrite:
            raise DatasetError(f"{out} already exists (use --overwrite to replace it)")
        self.staging = out.parent / f".{out.name}.tactool-partial"
        if self.staging.exists():
            shutil.rmtree(self.staging)  # left by an earlier run that died: it was never published
        out.parent.mkdir(parents=True, exist_ok=True)
        self.ds: Any = None
        self.features: dict[str, dict[str, Any]] | None = None
        self.sources: list[dict[str, Any]] = []
        self._hashes: list[Future[tuple[int, str]]] = []
        self._rgb = self._encoder_config()
        self._pool = ThreadPoolExecutor(max_workers=1)  # hashing overlaps with encoding
        self.gate_seconds = 0.0
        self._gates: list[npt.NDArray[np.float64]] = []  # per episode, for the phases sidecar

    def _encoder_config(self) -> Any:
        """lerobot's RGB encoder settings with the chosen codec; a bad codec fails here, before any log."""
        from lerobot.configs.video import RGBEncoderConfig, rgb_encoder_defaults

        enc = rgb_encoder_defaults()
        try:
            return RGBEncoderConfig(vcodec=self.opts.vcodec, pix_fmt=enc.pix_fmt, g=enc.g,
                                    crf=enc.crf if self.opts.crf is None else self.opts.crf,
                                    preset=enc.preset if self.opts.vcodec == enc.vcodec else None)
        except ValueError as err:
            raise DatasetError(f"--vcodec {self.opts.vcodec}: {err}") from err

    def _create(self, features: dict[str, dict[str, Any]]) -> None:
        lerobot_compat.quiet_encoders()
        n_videos = sum(1 for f in features.values() if f["dtype"] == "video")
        # All videos encode at once, one encoder each: sharing the cores among them beats every encoder
        # starting a thread per core (measured on 2 cores, 4 videos: 12% less wall time than the codec default).
        threads = self.opts.encoder_threads or max(1, (os.cpu_count() or 1) // max(1, n_videos))
        cls = lerobot_compat.dataset_class()
        self.ds = cls.create(
            repo_id=f"local/{self.out.name}", fps=FPS, features=features, root=self.staging,
            robot_type=ROBOT_TYPE, use_videos=True, video_backend=lerobot_compat.video_backend(),
            rgb_encoder=self._rgb, streaming_encoding=True, encoder_threads=threads,
            image_writer_threads=4 if self.opts.tactile_storage == "image" else 0,
        )
        self.features = features

    def write_episode(self, ep: Episode, frames: Iterator[dict[str, npt.NDArray[np.uint8]]],
                      on_frame: Callable[[int], None] | None = None) -> dict[str, Any]:
        """Stream one episode into the dataset; on any error nothing of it remains."""
        gate_state = GateState(self.opts.gate, self.opts.gate_resize)
        rho = np.zeros(ep.length)
        delta = np.zeros((ep.length, 2))
        started = time.perf_counter()
        digest = self._pool.submit(sha256_of, ep.source_path)  # overlaps with this episode's encoding
        try:
            for k, fr in enumerate(frames):
                if k == 0:
                    self._ensure_features(ep, fr)
                # CPU time of this thread: wall time here would count waits for the GIL, which the video
                # encoder threads hold in turn, as gate time.
                t0 = time.thread_time()
                dl, dr, r, g = gate_state.step(fr.get("tactile_left"), fr.get("tactile_right"))
                self.gate_seconds += time.thread_time() - t0
                delta[k] = (dl, dr)
                rho[k] = r
                frame: dict[str, Any] = {FEATURE_KEY[role]: img for role, img in fr.items()}
                frame[STATE] = ep.state[k]
                frame[ACTION] = ep.action[k]
                frame[SPACEMOUSE] = ep.spacemouse[k]
                if self.features is not None and CONTACT_RHO in self.features:
                    frame[CONTACT_DELTA] = delta[k].astype(np.float32)
                    frame[CONTACT_RHO] = np.array([r], dtype=np.float32)
                    frame[CONTACT_GATE] = np.array([g], dtype=np.float32)
                frame["task"] = ep.task
                self.ds.add_frame(frame)
                if on_frame is not None:
                    on_frame(k + 1)
            if self.ds is None or self.ds.writer.episode_buffer["size"] != ep.length:
                got = 0 if self.ds is None else self.ds.writer.episode_buffer["size"]
                raise DatasetError(f"{ep.source_path}: {got} frames read, the grid has {ep.length}")
            index = int(self.ds.meta.total_episodes)
            self.ds.save_episode()
        except BaseException:
            if self.ds is not None:
                self.ds.clear_episode_buffer()
            raise
        if self.features is not None and CONTACT_RHO in self.features:
            # the float32 values the parquet holds, so readers recomputing phases from it agree
            self._gates.append(gate(rho, self.opts.gate).astype(np.float32).astype(np.float64))
        record = self._episode_record(ep, index, rho, delta, time.perf_counter() - started)
        write_json(self.staging / EPISODE_META.format(index=index), record)
        self._hashes.append(digest)
        self.sources.append({"path": str(ep.source_path), "format": ep.source_format, "episode_index": index,
                             "mapping": ep.mapping})
        return record

    def _ensure_features(self, ep: Episode, fr: dict[str, npt.NDArray[np.uint8]]) -> None:
        shapes = {r: tuple(int(x) for x in fr[r].shape) for r in IMAGE_ROLES if r in fr}
        feats = build_features(shapes, ep.action_names, self.opts.tactile_storage)  # type: ignore[arg-type]
        if self.ds is None:
            self._create(feats)
            return
        assert self.features is not None
        if feats != self.features:
            diff = sorted({k for k in feats.keys() | self.features.keys()
                           if feats.get(k) != self.features.get(k)})
            raise DatasetError(f"{ep.source_path}: features differ from the dataset's first episode "
                               f"({', '.join(diff)}); convert it into a separate dataset")

    def _episode_record(self, ep: Episode, index: int, rho: npt.NDArray[np.float64],
                        delta: npt.NDArray[np.float64], seconds: float) -> dict[str, Any]:
        skew = ep.skew_ms
        g = self.opts.gate
        tail = rho[1:] if len(rho) > 1 else rho
        gv = gate(tail, g)  # over t >= 1, as tactool stats and the paper
        return {
            "episode_index": index,
            "source": {"path": str(ep.source_path), "format": ep.source_format},
            "task": ep.task,
            "length": ep.length,
            "duration_s": ep.length / FPS,
            "grid_start_ns": int(ep.grid_ns[0]),
            "mapping": ep.mapping,
            "success": ep.meta.get("success"),
            "operator": ep.meta.get("operator"),
            "notes": ep.meta.get("notes", []),
            "streams": {role: {"topic": p.topic, "msgtype": p.msgtype, "encoding": p.encoding,
                               "stamps": p.stamp_source, "stamps_reason": p.stamp_reason, **p.quality}
                        for role, p in ep.images.items()},
            "sync": {"skew_ms_mean": float(skew.mean()), "skew_ms_p95": float(np.percentile(skew, 95)),
                     "skew_ms_max": float(skew.max()),
                     "skew_ms": np.round(skew, 3).tolist()},
            "gate": {"rho_median": float(np.median(tail)), "rho_p90": float(np.percentile(tail, 90)),
                     "rho_mean": float(tail.mean()), "gate_mean": float(gv.mean()),
                     "gate_span": float((gv.max() - gv.min()) / (g.g_max - g.g_min))},
            "seconds": round(seconds, 3),
        }

    def close(self, rejected: list[dict[str, str]], extra: dict[str, Any] | None = None) -> Path:
        """Finalize parquet footers, write the manifest and publish the dataset at `out`."""
        if self.ds is None or int(self.ds.meta.total_episodes) == 0:
            self.abort()
            raise TactoolError("no episode was converted; nothing written")
        self.ds.finalize()
        for src, fut in zip(self.sources, self._hashes, strict=True):
            try:
                src["size_bytes"], src["sha256"] = fut.result()
            except OSError as err:
                self.abort()
                raise DatasetError(f"{src['path']}: cannot read it for its sha256: {err}") from err
        self._pool.shutdown()
        manifest = {
            "tactool_version": tactool.__version__,
            "lerobot_version": lerobot_compat.lerobot_version(),
            "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "gate": self._gate_section(),
            "sync": self.sync.to_dict(),
            "state_names": list(STATE_NAMES),
            "action": {"mode": self.action_mode, "names": (self.features or {}).get(ACTION, {}).get("names")},
            "tactile_storage": self.opts.tactile_storage,
            "video": {"vcodec": self.opts.vcodec, "crf": self.opts.crf},
            "sources": self.sources,
            "rejected": rejected,
            **(extra or {}),
        }
        write_json(self.staging / MANIFEST, manifest)
        if self._gates:
            ei = np.concatenate([np.full(len(g), i, dtype=np.int64) for i, g in enumerate(self._gates)])
            fi = np.concatenate([np.arange(len(g), dtype=np.int64) for g in self._gates])
            phases_io.write(self.staging / PHASES, ei, fi,
                            compute(ei, np.concatenate(self._gates), self.opts.phases), self.opts.phases)
        return self._publish()

    def _gate_section(self) -> dict[str, Any]:
        sec: dict[str, Any] = {
            "params": self.opts.gate.to_dict(), "computed_from": "raw tactile frames at ingest",
            "resolution": "raw" if (n := self.opts.gate_resize) is None else f"{n}x{n}",
            "phases": self.opts.phases.to_dict(),
        }
        if self.opts.gate_calibration is not None:
            sec["calibration"] = self.opts.gate_calibration
        return sec

    def _publish(self) -> Path:
        old = None
        if self.out.exists():
            old = self.out.parent / f".{self.out.name}.tactool-old"
            if old.exists():
                shutil.rmtree(old)
            self.out.rename(old)
        self.staging.rename(self.out)
        if old is not None:
            shutil.rmtree(old)
        return self.out

    def abort(self) -> None:
        if self.ds is not None and self.ds.writer is not None:
            try:
                self.ds.clear_episode_buffer()
                self.ds.finalize()
            except Exception:
                pass
        self._pool.shutdown(wait=True)
        shutil.rmtree(self.staging, ignore_errors=True)
