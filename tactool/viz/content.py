"""What one episode shows, gathered from a dataset or a raw log into one shape the logger consumes.

Images come in two forms: a video the viewer decodes itself (the episode's span of the dataset's mp4,
remuxed without re-encoding) or one encoded image (JPEG/PNG) per frame. The tactile difference images
|I_t - I_{t-1}| need the pixels, so the tactile views are decoded for them either way.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tactool.errors import DatasetError

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
VIEWER_CODECS = {"av1", "h264", "hevc", "vp9"}  # what the Rerun viewer decodes from an mp4 itself
DIFF_GAIN = 16.0  # |I_t - I_{t-1}| of a gel at rest is well under a grey level: amplified to be seen
JPEG_QUALITY = 85


@dataclass
class VideoAsset:
    """An mp4 the viewer decodes; frame k is shown at timestamps_ns[k] of the video."""

    mp4: bytes


@dataclass
class EncodedFrames:
    blobs: list[bytes]
    media_type: str  # image/jpeg or image/png


@dataclass
class Series:
    """A multi-dimensional scalar series, (T, D), with one name per dimension."""

    values: F64
    names: list[str]


@dataclass
class EpisodeView:
    title: str
    length: int
    fps: float
    task: str
    images: dict[str, VideoAsset | EncodedFrames] = field(default_factory=dict)  # entity name -> frames
    diffs: dict[str, EncodedFrames] = field(default_factory=dict)  # tactile side -> difference images
    series: dict[str, Series] = field(default_factory=dict)  # plot name -> series
    rho: F64 | None = None
    gate: F64 | None = None
    phase: npt.NDArray[np.int8] | None = None
    gate_on: float = 0.75
    gate_off: float = 0.5
    meta_text: str = ""


def encode(frame: U8, media_type: str = "image/jpeg") -> bytes:
    """RGB uint8 -> JPEG (or PNG) bytes."""
    import cv2

    ext = ".png" if media_type == "image/png" else ".jpg"
    params = [] if ext == ".png" else [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
    # cvtColor, not a [..., ::-1] copy: 0.03 ms against 3 ms for a 400x700 frame
    ok, buf = cv2.imencode(ext, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"cannot encode a {frame.shape} frame as {media_type}")
    return bytes(buf.tobytes())


def diff_jpeg(frame: U8, prev: U8 | None) -> bytes:
    """JPEG of DIFF_GAIN * |I_t - I_{t-1}| (black for the first frame)."""
    import cv2

    d = np.zeros_like(frame) if prev is None else cv2.convertScaleAbs(cv2.absdiff(frame, prev), alpha=DIFF_GAIN)
    return encode(np.asarray(d, dtype=np.uint8))


def diff_images(frames: Iterable[U8], on_frame: Callable[[], None] | None = None) -> EncodedFrames:
    """The difference image of every frame, holding two frames at a time."""
    blobs: list[bytes] = []
    prev: U8 | None = None
    for f in frames:
        blobs.append(diff_jpeg(f, prev))
        prev = f
        if on_frame is not None:
            on_frame()
    return EncodedFrames(blobs, "image/jpeg")


def episode_mp4(root: Path, key: str, ep: dict[str, Any]) -> bytes:
    """The episode's span of a chunk's mp4 as an mp4 of its own: packets copied, not re-encoded."""
    import av

    from tactool.dataset.frames import video_span
    from tactool.dataset.reader import info

    path, begin = video_span(root, key, ep)
    start = begin - 0.5 / float(info(root).get("fps", 30))
    length = int(ep["length"])
    buf = io.BytesIO()
    n = 0
    try:
        with av.open(str(path)) as src:
            stream = src.streams.video[0]
            tb = stream.time_base or Fraction(1, 1)
            with av.open(buf, "w", format="mp4") as out:
                dst = out.add_stream_from_template(stream, opaque=True)
                if start > 0:
                    src.seek(int(start / tb), stream=stream, backward=True)
                first: int | None = None
                for pkt in src.demux(stream):
                    if pkt.pts is None or float(pkt.pts * tb) < start:
                        continue
                    if n == length:
                        break
                    if first is None:
                        if not pkt.is_keyframe:
                            raise DatasetError(f"{path}: episode {ep['episode_index']} of {key} does not start "
                                               "on a keyframe")
                        first = pkt.pts
                    pkt.pts -= first
                    if pkt.dts is not None:
                        pkt.dts -= first
                    pkt.stream = dst
                    out.mux(pkt)
                    n += 1
    except av.error.FFmpegError as err:
        raise DatasetError(f"{path}: cannot read {key} of episode {ep['episode_index']}: {err}") from err
    if n != length:
        raise DatasetError(f"{path}: {key} of episode {ep['episode_index']} has {n} frames, the episode {length}")
    return buf.getvalue()


def video_codec(root: Path, key: str) -> str | None:
    """The codec info.json records for a video feature (lerobot writes video.codec)."""
    from tactool.dataset.reader import info

    return (info(root)["features"][key].get("info") or {}).get("video.codec")


def _decoded_jpegs(root: Path, key: str, ep: dict[str, Any]) -> EncodedFrames:
    from tactool.dataset.frames import episode_frames

    return EncodedFrames([encode(f) for f in episode_frames(root, key, ep)], "image/jpeg")


def _stored_images(root: Path, key: str, index: int) -> EncodedFrames:
    """PNG/JPEG bytes as the parquet holds them (no decode, no re-encode)."""
    from tactool.dataset.frames import stored_images

    blobs = [data for _, _, data in stored_images(root, key, index)]
    media = "image/png" if blobs and blobs[0][:4] == b"\x89PNG" else "image/jpeg"
    return EncodedFrames(blobs, media)


def entity_name(key: str) -> str:
    """observation.images.wrist -> cameras/wrist, observation.tactile.left -> tactile/left."""
    parts = key.split(".")
    if key.startswith("observation.images."):
        return "cameras/" + "_".join(parts[2:])
    if key.startswith("observation.tactile."):
        return "tactile/" + "_".join(parts[2:])
    return "images/" + key.replace(".", "_")


def from_dataset(root: Path, episode_index: int, diffs: bool = True,
                 on_frame: Callable[[], None] | None = None) -> EpisodeView:
    from tactool.dataset import phasefile as phases_io
    from tactool.dataset.frames import episode_frames, storage
    from tactool.dataset.reader import episode_meta_of, episodes_table, float_features, info, read_columns
    from tactool.dataset.schema import CONTACT_GATE, CONTACT_RHO

    inf = info(root)
    eps = {int(e["episode_index"]): e for e in episodes_table(root)}
    if episode_index not in eps:
        raise DatasetError(f"{root}: no episode {episode_index} (it has {len(eps)}: 0..{max(eps, default=-1)})")
    ep = eps[episode_index]
    fps = float(inf.get("fps", 30))
    feats = inf["features"]
    numeric = float_features(inf)
    cols = read_columns(root, list(numeric), [episode_index])
    task = str((ep.get("tasks") or [""])[0])
    view = EpisodeView(title=f"{root.name} · episode {episode_index}", length=int(ep["length"]), fps=fps,
                       task=task)
    image_keys = [k for k, v in feats.items() if v.get("dtype") in ("video", "image")]
    tactile = [k for k in image_keys if k.startswith("observation.tactile.")]
    for key in image_keys:
        if storage(root, key) == "image":
            view.images[entity_name(key)] = _stored_images(root, key, episode_index)
        elif video_codec(root, key) in VIEWER_CODECS:
            view.images[entity_name(key)] = VideoAsset(episode_mp4(root, key, ep))
        else:  # a codec the viewer cannot play: decoded here, shown as JPEG frames
            view.images[entity_name(key)] = _decoded_jpegs(root, key, ep)
    if diffs and tactile:
        with ThreadPoolExecutor(max_workers=len(tactile)) as pool:
            futs = {k: pool.submit(diff_images, episode_frames(root, k, ep), on_frame if i == 0 else None)
                    for i, k in enumerate(tactile)}
            view.diffs = {entity_name(k) + "_diff": f.result() for k, f in futs.items()}
    for key, names in numeric.items():
        if key in (CONTACT_RHO, CONTACT_GATE):
            continue
        view.series[key] = Series(cols[key].reshape(view.length, -1), names)
    if CONTACT_RHO in cols and CONTACT_GATE in cols:
        view.rho = cols[CONTACT_RHO].reshape(-1)
        view.gate = cols[CONTACT_GATE].reshape(-1)
        ph, params, _ = phases_io.load(root)
        view.phase = ph["phase"][ph["episode_index"] == episode_index].astype(np.int8)
        view.gate_on, view.gate_off = params.on, params.off
    meta = episode_meta_of(root, episode_index)
    if meta is not None:
        skew = np.asarray((meta.get("sync") or {}).get("skew_ms") or [], dtype=np.float64)
        if len(skew) == view.length:
            view.series["sync.skew_ms"] = Series(skew.reshape(-1, 1), ["worst stream"])
        short = {k: v for k, v in meta.items() if k not in ("sync", "mapping")}
        short["sync"] = {k: v for k, v in (meta.get("sync") or {}).items() if k != "skew_ms"}
        view.meta_text = "```json\n" + json.dumps(short, indent=1) + "\n```"
    else:
        view.meta_text = f"episode {episode_index} of {root} (no tactool metadata)"
    return view


def from_log(path: Path, mapping_file: Path | None = None, diffs: bool = True,
             on_frame: Callable[[], None] | None = None) -> EpisodeView:
    """A raw log through the same sources, decoders, sync and gate as `convert`; frames JPEG-encoded."""
    from tactool import mapping as mapping_mod
    from tactool.core.episode import SPACEMOUSE_NAMES, STATE_NAMES
    from tactool.core.gate import GateStage
    from tactool.core.phases import PhaseParams, segment
    from tactool.core.roles import is_tactile_key
    from tactool.logjob import open_job

    mfile = mapping_mod.load_mapping_file(mapping_file) if mapping_file else None
    with open_job(path, mapping_file=mfile) as job:
        ep, task = job.episode, job.episode.task
        view = EpisodeView(title=f"{path.name}", length=ep.length, fps=30.0, task=task)
        blobs: dict[str, list[bytes]] = {k: [] for k in ep.images}  # feature key -> JPEGs
        diff_blobs: dict[str, list[bytes]] = {k: [] for k in ep.images if is_tactile_key(k)}
        prev: dict[str, U8] = {}
        rho = np.zeros(ep.length)
        for k, gf in enumerate(GateStage()(job.frames())):
            for role, img in gf.images.items():
                blobs[role].append(encode(img))
                if diffs and role in diff_blobs:
                    diff_blobs[role].append(diff_jpeg(img, prev.get(role)))
                    prev[role] = img
            rho[k] = gf.rho
            if on_frame is not None:
                on_frame()
    for key, b in blobs.items():
        view.images[entity_name(key)] = EncodedFrames(b, "image/jpeg")
    view.diffs = {entity_name(k) + "_diff": EncodedFrames(b, "image/jpeg") for k, b in diff_blobs.items() if b}
    from tactool.core.gate import gate

    view.series["observation.state"] = Series(ep.state.astype(np.float64), list(STATE_NAMES))
    view.series["action"] = Series(ep.action.astype(np.float64), list(ep.action_names))
    view.series["teleop.spacemouse"] = Series(ep.spacemouse.astype(np.float64), list(SPACEMOUSE_NAMES))
    if ep.images:
        plans = sorted(ep.images.values(), key=lambda p: p.role)
        view.series["sync.skew_ms"] = Series(
            np.stack([p.skew_ns / 1e6 for p in plans], axis=1).astype(np.float64), [p.role for p in plans])
    if any(is_tactile_key(k) for k in ep.images):
        view.rho = rho
        view.gate = gate(rho)
        view.phase = segment(view.gate, PhaseParams())
    view.meta_text = "```json\n" + json.dumps({"source": str(path), "format": ep.source_format, "task": task,
                                                "length": ep.length, "mapping": job.mapping,
                                                "streams": {p.role: {"topic": p.topic,
                                                                     **{k: v for k, v in p.quality.items()
                                                                        if k != "gaps"}}
                                                            for p in ep.images.values()},
                                                "notes": ep.meta.get("notes", [])}, indent=1) + "\n```"
    return view
