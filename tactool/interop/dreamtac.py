"""A tactool dataset -> the Dream-Tac authors' HDF5 layout, one file per episode (tactool/schemas/dreamtac-hdf5.md)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

import tactool
from tactool.core.roles import IMAGE_ROLES
from tactool.dataset.schema import ACTION, CONTACT_DELTA, CONTACT_GATE, CONTACT_RHO, SPACEMOUSE
from tactool.errors import DatasetError
from tactool.interop.common import ExportResult, Progress, SourceEpisode, notes_text, run_export
from tactool.sources import hdf5 as layout

# role -> camera name in the file: the inverse of the reader's default guess, so an export reads back as it was
DEFAULT_CAMERAS: dict[str, str] = {role: cam for cam, role in layout.DEFAULT_CAMERA_ROLES.items()}


def parse_cameras(text: str | None) -> dict[str, str]:
    """"third_person=cam_high,wrist=cam_front" -> role -> camera name, over the defaults."""
    out = dict(DEFAULT_CAMERAS)
    for part in (p.strip() for p in (text or "").split(",")):
        if not part:
            continue
        role, sep, cam = (s.strip() for s in part.partition("="))
        if not sep or role not in IMAGE_ROLES or not cam or "/" in cam or layout.ROLE_SEP in cam:
            raise DatasetError(f"--cameras {text!r}: expected ROLE=NAME pairs, ROLE one of "
                               f"{', '.join(IMAGE_ROLES)} and NAME without '/' or '{layout.ROLE_SEP}'")
        out[role] = cam
    if len(set(out.values())) != len(out):
        raise DatasetError(f"--cameras {text!r}: two roles would share one camera name")
    return out


def export_dreamtac(dataset: Path, out: Path, *, episodes: list[int] | None = None, quality: int = 95,
                    cameras: Mapping[str, str] | None = None, overwrite: bool = False,
                    progress: Progress | None = None) -> ExportResult:
    """Write `out`/episode_NNNNNN.hdf5 for each chosen episode (all by default); JPEG `quality` 1..100."""
    if not 1 <= quality <= 100:
        raise DatasetError(f"--quality {quality}: expected 1..100")
    names = dict(DEFAULT_CAMERAS if cameras is None else cameras)

    def write(ep: SourceEpisode, stage: Path, tick: Callable[[], None]) -> Path:
        path = stage / f"episode_{ep.index:06d}.hdf5"
        _write_episode(ep, path, names, quality, tick)
        return path

    return run_export(dataset, out, episodes, overwrite, write, progress)


def _write_episode(ep: SourceEpisode, path: Path, cameras: Mapping[str, str], quality: int,
                   tick: Callable[[], None]) -> None:
    import cv2
    import h5py

    n = ep.length
    q, width, pos, rot = ep.robot()
    with h5py.File(path, "w") as f:
        f.create_dataset(layout.JOINT, data=q.astype(np.float32))
        f.create_dataset(layout.GRIPPER, data=width.astype(np.float32))
        f.create_dataset(layout.POSE, data=np.concatenate([pos, rot], axis=1).astype(np.float32))
        if ACTION in ep.cols:
            a = f.create_dataset(layout.ACTION, data=ep.cols[ACTION].astype(np.float32))
            if ep.names.get(ACTION):
                a.attrs["names"] = ep.names[ACTION]
        f.create_dataset(layout.TIMESTAMPS, data=np.arange(n, dtype=np.float64) / ep.fps)
        for key, name in ((CONTACT_RHO, "rho"), (CONTACT_GATE, "gate"), (CONTACT_DELTA, "delta")):
            if key in ep.cols:
                col = ep.cols[key].astype(np.float32)
                f.create_dataset(f"{layout.CONTACT}/{name}", data=col[:, 0] if col.shape[1] == 1 else col)
        if ep.gripper_from_buttons:
            f.create_dataset(layout.SPACEMOUSE, data=ep.cols[SPACEMOUSE].astype(np.float32))
        _attrs(f.attrs, ep)
        streams = {}
        for role in ep.image_keys:
            ds = f.create_dataset(f"{layout.IMAGES}/{cameras[role]}", (n,), dtype=h5py.vlen_dtype(np.uint8))
            ds.attrs["role"] = role  # tactool's extra: the reader takes it over its guess from the name
            streams[role] = ds
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        for i, frames in enumerate(ep.frames()):
            for role, frame in frames.items():
                ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(frame[..., ::-1]), params)  # RGB -> BGR
                if not ok:
                    raise DatasetError(f"{ep.root}: cannot JPEG-encode {ep.image_keys[role]} of episode "
                                       f"{ep.index}, frame {i}")
                streams[role][i] = buf.reshape(-1)
            tick()
        if not ep.image_keys:
            for _ in range(n):
                tick()


def _attrs(attrs: Any, ep: SourceEpisode) -> None:
    meta = ep.meta
    attrs["task"] = ep.task
    attrs["language_instruction"] = ep.task
    attrs["fps"] = ep.fps
    attrs["episode_index"] = ep.index
    attrs["dataset"] = str(ep.root)
    attrs["tactool_version"] = tactool.__version__
    source = meta.get("source") or {}
    if source.get("path"):
        attrs["source"] = str(source["path"])
    if source.get("format"):
        attrs["source_format"] = str(source["format"])
    if meta.get("success") is not None:
        attrs["success"] = bool(meta["success"])
    if meta.get("operator"):
        attrs["operator"] = str(meta["operator"])
    if (notes := notes_text(meta)) is not None:
        attrs["notes"] = notes
