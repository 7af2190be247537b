"""A corpus of bad input, generated here: each bad log is rejected with one line that names the file (and the
topic, message index, time where they apply), the good logs of the same run still convert, the exit status
is non-zero, and nothing partial is left behind."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from tactool.dataset.lerobot_compat import open_dataset
from tactool.synth import SynthConfig, write_logs


def _png_header(width: int, height: int) -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def _nan_state(ep: Path) -> None:
    df = pd.read_parquet(ep / "robot_state.parquet")
    df.loc[5, "q_3"] = np.nan
    df.to_parquet(ep / "robot_state.parquet")


def _size_change(ep: Path) -> None:
    f = ep / "tactile_left" / "000010.png"
    img = cv2.imread(str(f))
    cv2.imwrite(str(f), cv2.resize(img, (img.shape[1] * 2, img.shape[0])))


def _time_jump_back(ep: Path) -> None:
    f = ep / "wrist" / "timestamps.csv"
    t = pd.read_csv(f)
    t.loc[10, ["timestamp_ns", "header_ns"]] -= 10**9
    t.to_csv(f, index=False)


def _no_robot_state(ep: Path) -> None:
    (ep / "robot_state.parquet").unlink()


def _single_message(ep: Path) -> None:
    d = ep / "tactile_left"
    pd.read_csv(d / "timestamps.csv").iloc[:1].to_csv(d / "timestamps.csv", index=False)
    for f in sorted(d.glob("*.png"))[1:]:
        f.unlink()


def _absurd_header(ep: Path) -> None:
    (ep / "third_person" / "000000.png").write_bytes(_png_header(100_000, 100_000))


def _empty_image(ep: Path) -> None:
    (ep / "wrist" / "000003.png").write_bytes(b"")


def _task_not_utf8(ep: Path) -> None:
    (ep / "episode.json").write_bytes(b'{"task": "peel \xff\xfe the cucumber"}')


# case -> (how the log is broken, what the one error line must say besides the log's path)
BAD: dict[str, tuple[Callable[[Path], None], list[str]]] = {
    "nan_proprioception": (_nan_state, ["topic robot_state", "message 5", "t=", "NaN/inf"]),
    "image_size_changes": (_size_change, ["topic tactile_left", "message 10", "mid-episode"]),
    "timestamps_jump_back": (_time_jump_back, ["wrist/timestamps.csv", "row 10", "time order"]),
    "required_role_missing": (_no_robot_state, ["no robot state", "--mapping"]),
    "single_message_topic": (_single_message, ["topic tactile_left", "only 1 message"]),
    "absurd_image_header": (_absurd_header, ["topic third_person", "message 0", "100000x100000"]),
    "empty_image_file": (_empty_image, ["topic wrist", "message 3", "unreadable"]),
    "task_not_utf8": (_task_not_utf8, ["episode.json", "utf-8"]),
}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path], list[Path]]:
    """Folder-format logs: two good ones, one broken log per case, and two whose oddities are recoverable."""
    root = tmp_path_factory.mktemp("corpus")
    n = len(BAD) + 4
    logs = write_logs(root / "logs", SynthConfig(format="folder", episodes=n, seconds=1.5, scale=0.1, seed=9))
    bad = {}
    for (name, (breaker, _)), log in zip(BAD.items(), logs[2:], strict=False):
        breaker(log)
        bad[name] = log
    zero, escape = logs[-2], logs[-1]
    f = zero / "tactile_right" / "timestamps.csv"
    t = pd.read_csv(f)
    t["header_ns"] = 0  # a driver that leaves header.stamp at 0: log time is used instead, and recorded
    t.to_csv(f, index=False)
    (escape / "episode.json").write_text(json.dumps({"task": "../../../escaped"}))  # a task is text, not a path
    return root, bad, [logs[0], logs[1], zero, escape]


def test_each_bad_log_is_rejected_in_one_line(corpus: tuple[Path, dict[str, Path], list[Path]]) -> None:
    root, bad, good = corpus
    out = root / "ds"
    p = subprocess.run([sys.executable, "-m", "tactool", "convert", str(root / "logs"), "--out", str(out),
                        "--json", "--quiet"], capture_output=True, text=True, check=False)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    res = json.loads(p.stdout)
    rejected = {Path(r["path"]): r["error"] for r in res["rejected"]}
    assert set(rejected) == set(bad.values())
    for name, log in bad.items():
        msg = rejected[log]
        assert "\n" not in msg and str(log) in msg, (name, msg)
        for part in BAD[name][1]:
            assert part in msg, (name, part, msg)
    # the good logs (and the recoverable ones) are all there, whole, loadable by lerobot
    assert res["episodes"] == len(good)
    ds = open_dataset(out)
    assert ds.meta.total_episodes == len(good)
    man = json.loads((out / "meta" / "tactool" / "manifest.json").read_text())
    assert [Path(s["path"]) for s in man["sources"]] == sorted(good)
    assert len(man["rejected"]) == len(bad)
    metas = [json.loads(f.read_text()) for f in sorted((out / "meta" / "tactool" / "episodes").glob("*.json"))]
    zero = next(m for m in metas if m["source"]["path"] == str(good[2]))
    assert zero["streams"]["tactile_right"]["stamps"] == "log"
    assert any(m["task"] == "../../../escaped" for m in metas)
    assert not (root / "escaped").exists() and not (root.parent / "escaped").exists()
    assert not list(root.glob(".*tactool-partial"))  # no staging left behind


def test_all_bad_exits_nonzero_and_writes_nothing(corpus: tuple[Path, dict[str, Path], list[Path]],
                                                  tmp_path: Path) -> None:
    _, bad, _ = corpus
    out = tmp_path / "ds"
    p = subprocess.run([sys.executable, "-m", "tactool", "convert", *map(str, bad.values()), "--out", str(out),
                        "--quiet"], capture_output=True, text=True, check=False)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert not out.exists() and not list(tmp_path.glob(".*"))
    assert p.stderr.count("rejected ") == len(bad)
