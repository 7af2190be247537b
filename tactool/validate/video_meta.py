"""info.json's video metadata against the mp4 streams: codec, pixel format, size, frame rate and keyframe
interval, per video feature and per video file of it, as PyAV opens the stream. The keyframes are counted from
the packets (demuxed, not decoded). A declared g the stream does not keep is not cosmetic: a frame is decoded
from the keyframe before it, so random access costs as many decodes as the keyframes are apart."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tactool.validate.context import INFO, Ctx

FPS_TOL = 1e-3  # relative: a declared frame rate against the stream's average rate


@dataclass(frozen=True)
class StreamMeta:
    """What a video file's first video stream holds, as PyAV reads it."""

    codec: str  # the codec's own name (av1, h264), not the decoder's (libdav1d, libaom-av1)
    pix_fmt: str | None
    height: int
    width: int
    fps: float | None  # average frame rate
    frames: int
    keyframes: int
    max_gap: int  # the most frames from a keyframe to the next one (or to the end of the file)
    typical_gap: int  # the median of those gaps


def probe(path: Path) -> StreamMeta:
    """The stream's metadata and keyframe gaps, from its packets (nothing decoded). Raises av's errors and
    IndexError (no video stream)."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        cc = s.codec_context
        pts: list[int] = []
        key: list[bool] = []
        for p in c.demux(s):
            if p.size and p.pts is not None:
                pts.append(int(p.pts))
                key.append(bool(p.is_keyframe))
        rate = s.average_rate or s.base_rate or s.guessed_rate
        codec, pix_fmt, height, width = cc.codec.canonical_name, cc.pix_fmt, int(cc.height), int(cc.width)
    n = len(pts)
    # gaps in presentation order: with B-frames, decode order differs
    is_key = np.asarray(key, dtype=bool)[np.argsort(np.asarray(pts, dtype=np.int64), kind="stable")]
    bounds = np.unique(np.concatenate([[0], np.flatnonzero(is_key), [n]]))
    gaps = np.diff(bounds) if n else np.zeros(1, dtype=np.int64)
    return StreamMeta(str(codec), None if pix_fmt is None else str(pix_fmt), height, width,
                      None if rate is None else float(rate), n, int(is_key.sum()), int(gaps.max()),
                      round(float(np.median(gaps))))


def canonical_codec(name: str) -> str:
    """A declared codec as the codec's own name: "libsvtav1" (an encoder) and "av1" are both "av1"."""
    import av

    for mode in ("r", "w"):
        try:
            return str(av.codec.Codec(name, mode).canonical_name)
        except ValueError:  # av's UnknownCodecError: no such decoder (or encoder)
            continue
    return name


def video_files(ctx: Ctx, key: str) -> list[Path]:
    """The video files of `key` that the selected episodes use, in order, each once."""
    out: dict[Path, None] = {}
    for e in ctx.selected:
        m = ctx.meta_rows[e]
        try:
            rel = str(ctx.info["video_path"]).format(video_key=key, chunk_index=int(m[f"videos/{key}/chunk_index"]),
                                                     file_index=int(m[f"videos/{key}/file_index"]))
        except (KeyError, TypeError, ValueError):
            continue  # the videos check reports an episode without a video span
        out[ctx.root / rel] = None
    return list(out)


def _check_video_meta(ctx: Ctx) -> None:
    import av

    files = {k: video_files(ctx, k) for k in ctx.keys("video")}
    total, done = sum(len(v) for v in files.values()), 0
    for key, paths in files.items():
        feature = ctx.features[key]
        declared = feature.get("info")
        if not isinstance(declared, dict):
            ctx.skip(f"{key}: {INFO} declares no video info (video.*); only its shape and the fps are compared")
            declared = {}
        for path in paths:
            done += 1
            ctx.tick(done, total)
            if not path.is_file():
                continue  # the videos check reports a missing file
            try:
                meta = probe(path)
            except (av.error.FFmpegError, IndexError):
                continue  # the videos check reports an unreadable one
            for message in compare(declared, list(feature.get("shape") or []), ctx.fps, meta):
                ctx.add("error", message, file=ctx.rel(path), key=key)


def compare(declared: dict[str, Any], shape: list[Any], fps: float, meta: StreamMeta) -> list[str]:
    """One line per disagreement between a feature's declared video info (and shape, and the dataset's fps)
    and the stream."""
    out = []
    size = f"{meta.height}x{meta.width} (height x width)"
    codec = declared.get("video.codec")
    if isinstance(codec, str) and canonical_codec(codec).lower() != meta.codec.lower():
        out.append(f"{INFO} declares video.codec {codec!r}, the stream is {meta.codec!r}")
    pix_fmt = declared.get("video.pix_fmt")
    if isinstance(pix_fmt, str) and pix_fmt != meta.pix_fmt:
        out.append(f"{INFO} declares video.pix_fmt {pix_fmt!r}, the stream is {meta.pix_fmt!r}")
    h, w = declared.get("video.height"), declared.get("video.width")
    if (h is not None or w is not None) and (h, w) != (meta.height, meta.width):
        out.append(f"{INFO} declares video.height x video.width {h}x{w}, the stream is {size}")
    if len(shape) >= 2 and list(shape[:2]) != [meta.height, meta.width]:
        out.append(f"the feature's shape is {shape}, the stream is {size}")
    want = declared.get("video.fps")
    name = "video.fps" if isinstance(want, int | float) else "fps"
    want = want if isinstance(want, int | float) else fps
    if meta.fps is None:
        out.append(f"{INFO} declares {name} {want:g}, the stream has no frame rate")
    elif want and abs(meta.fps - float(want)) > FPS_TOL * float(want):
        out.append(f"{INFO} declares {name} {want:g}, the stream's average frame rate is {meta.fps:.6g}")
    g = declared.get("video.g")
    # more keyframes than g asks for is fine (encoders add them at scene cuts and episode starts); fewer is not
    if isinstance(g, int) and not isinstance(g, bool) and g > 0 and meta.max_gap > g:
        out.append(f"{INFO} declares video.g {g} (a keyframe at least every {g} frames), the stream has "
                   f"{meta.keyframes} keyframe(s) in {meta.frames} frames, up to {meta.max_gap} frames apart "
                   f"(typically {meta.typical_gap}): reading a frame may decode {meta.max_gap - 1} others first")
    return out


CHECKS = {"video_meta": _check_video_meta}
