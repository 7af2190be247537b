"""`tactool validate`'s video_meta check: what info.json declares of each video feature (codec, pixel format,
size, frame rate, keyframe interval g) against the mp4 streams; the expected values are read from the streams."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.validate import validate
from tactool.validate.video_meta import canonical_codec

runner = CliRunner()
INFO = "meta/info.json"
WRIST = "observation.images.wrist"


def _mp4(key: str) -> str:
    return f"videos/{key}/chunk-000/file-000.mp4"


def _stream(path: Path) -> dict[str, Any]:
    """What the file holds, read here with PyAV on its own: size, rate, frames, keyframe positions."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        packets = sorted((int(p.pts), bool(p.is_keyframe)) for p in c.demux(s) if p.size and p.pts is not None)
        out = {"height": s.codec_context.height, "width": s.codec_context.width, "fps": float(s.average_rate or 0),
               "pix_fmt": s.codec_context.pix_fmt, "codec": s.codec_context.codec.canonical_name}
    keys = [i for i, (_, k) in enumerate(packets) if k]
    return {**out, "frames": len(packets), "keyframes": keys,
            "max_gap": int(np.diff([*keys, len(packets)]).max())}


def _edit_info(root: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    doc = json.loads((root / INFO).read_text())
    edit(doc["features"])
    (root / INFO).write_text(json.dumps(doc, indent=1))


def _messages(problems: list[Any], key: str) -> list[str]:
    return [p.message for p in problems if p.check == "video_meta" and p.key == key]


def test_tactool_dataset_passes(small_dataset: Path) -> None:
    report = validate(small_dataset, gate=False)
    assert "video_meta" in report.checked
    assert [p.message for p in report.problems] == []
    info = json.loads((small_dataset / INFO).read_text())["features"][WRIST]["info"]
    got = _stream(small_dataset / _mp4(WRIST))
    # what the check accepted is what the stream holds
    assert got["max_gap"] <= info["video.g"] and canonical_codec(info["video.codec"]) == got["codec"]


def test_declared_metadata_against_the_streams(tmp_path: Path, small_dataset: Path) -> None:
    """One wrong declaration per video feature; each is reported on its own file and key, with both values."""
    root = Path(shutil.copytree(small_dataset, tmp_path / "ds"))
    keys = ["observation.images.third_person", WRIST, "observation.tactile.left", "observation.tactile.right"]
    streams = {k: _stream(root / _mp4(k)) for k in keys}
    wrong_g = streams[WRIST]["max_gap"] - 1
    big = (2 * streams[keys[3]]["height"], 2 * streams[keys[3]]["width"])

    def edit(features: dict[str, Any]) -> None:
        features[keys[0]]["info"]["video.pix_fmt"] = "yuv444p"
        features[WRIST]["info"]["video.g"] = wrong_g
        features[keys[2]]["info"]["video.fps"] = 15
        features[keys[3]]["shape"] = [*big, 3]
        features[keys[3]]["info"].update({"video.height": big[0], "video.width": big[1]})

    _edit_info(root, edit)
    report = validate(root, gate=False)
    (pix,) = _messages(report.problems, keys[0])
    assert f"video.pix_fmt 'yuv444p', the stream is {streams[keys[0]]['pix_fmt']!r}" in pix
    assert pix.startswith(f"{_mp4(keys[0])}, {keys[0]}: ")
    (g,) = _messages(report.problems, WRIST)
    s = streams[WRIST]
    assert f"video.g {wrong_g} " in g and f"{len(s['keyframes'])} keyframe(s) in {s['frames']} frames" in g
    assert f"up to {s['max_gap']} frames apart" in g
    (fps,) = _messages(report.problems, keys[2])
    assert f"video.fps 15, the stream's average frame rate is {streams[keys[2]]['fps']:.6g}" in fps
    size = _messages(report.problems, keys[3])
    stream_size = f"the stream is {streams[keys[3]]['height']}x{streams[keys[3]]['width']} (height x width)"
    assert len(size) == 2 and all(stream_size in m for m in size)
    assert any(f"video.height x video.width {big[0]}x{big[1]}" in m for m in size)
    assert any(f"shape is [{big[0]}, {big[1]}, 3]" in m for m in size)


def test_more_keyframes_than_g_asks_for_is_fine(tmp_path: Path, small_dataset: Path) -> None:
    root = Path(shutil.copytree(small_dataset, tmp_path / "ds"))
    loose = 4 * _stream(root / _mp4(WRIST))["max_gap"]
    _edit_info(root, lambda f: f[WRIST]["info"].__setitem__("video.g", loose))
    assert _messages(validate(root, gate=False).problems, WRIST) == []


def _reencode_long_gop(path: Path, gop: int) -> str:
    """The video's frames re-encoded (same size, timestamps and count) with a keyframe only every `gop` frames
    and no scene-cut keyframes; returns the codec used."""
    import av

    codec = next((c for c in ("libsvtav1", "libx264") if c in av.codecs_available), None)
    if codec is None:
        pytest.skip("PyAV has neither libsvtav1 nor libx264")
    options = {"svtav1-params": "scd=0", "preset": "12"} if codec == "libsvtav1" else \
        {"x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0"}
    tmp = path.with_name("long-gop.mp4")
    with av.open(str(path)) as src, av.open(str(tmp), "w", format="mp4") as dst:
        s = src.streams.video[0]
        out = dst.add_stream(codec, rate=round(float(s.average_rate or 30)), options=options)
        assert isinstance(out, av.video.stream.VideoStream)
        out.width, out.height, out.pix_fmt, out.gop_size = s.width, s.height, "yuv420p", gop
        out.time_base = Fraction(s.time_base or Fraction(1, 15360))
        for frame in src.decode(s):
            new = av.VideoFrame.from_ndarray(frame.to_ndarray(format="rgb24"), format="rgb24")
            new.pts, new.time_base = frame.pts, frame.time_base
            for p in out.encode(new):
                dst.mux(p)
        for p in out.encode():
            dst.mux(p)
    tmp.replace(path)
    return codec


def test_reencoded_video_with_a_long_gop_is_reported(tmp_path: Path, small_dataset: Path) -> None:
    root = Path(shutil.copytree(small_dataset, tmp_path / "ds"))
    before = _stream(root / _mp4(WRIST))
    codec = _reencode_long_gop(root / _mp4(WRIST), 300)
    after = _stream(root / _mp4(WRIST))
    assert after["frames"] == before["frames"] and after["max_gap"] > 2  # the premise: fewer keyframes, same frames
    res = runner.invoke(app, ["validate", str(root), "--no-gate", "--json"])
    assert res.exit_code == 1, res.output
    problems = json.loads(res.stdout)["problems"]
    errors = [p for p in problems if p["level"] == "error"]
    mine = [p["message"] for p in errors if p["check"] == "video_meta" and p["key"] == WRIST]
    assert any("video.g 2 " in m and f"{len(after['keyframes'])} keyframe(s) in {after['frames']} frames" in m
               and f"up to {after['max_gap']} frames apart" in m for m in mine), mine
    # the frames still line up with the rows: only the metadata check objects (and the codec, with x264)
    assert {p["check"] for p in errors} == {"video_meta"}
    assert all(p["key"] == WRIST for p in errors)
    assert len(mine) == (1 if codec == "libsvtav1" else 2)
