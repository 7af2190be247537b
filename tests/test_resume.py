"""Crash safety: a conversion killed at any moment keeps the target as it was and every finished episode;
`--resume` and `--append` then give exactly what an uninterrupted run gives."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tactool.convert import ConvertOptions, convert
from tactool.dataset.staging import SHARD_META, staging_dir
from tactool.dataset.writer import WriterOptions
from tactool.errors import DatasetError, Interrupted
from tests.helpers import QuietProgress, episodes_meta

pytestmark = pytest.mark.slow  # every test here runs whole conversions, many of them killed and resumed
VOLATILE = {"manifest.json": ("created_utc", "history"), "episode": ("seconds",)}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from tactool.synth import SynthConfig, write_logs

    cfg = SynthConfig(format="mcap", episodes=3, seconds=2.0, task="mixed", scale=0.25, seed=11)
    return write_logs(tmp_path_factory.mktemp("resume_logs") / "logs", cfg)


def _run(logs: list[Path], out: Path, *flags: str, kill_at: str | None = None,
         after_s: float | None = None) -> int:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    env.pop("TACTOOL_KILL_AT", None)
    if kill_at:
        env["TACTOOL_KILL_AT"] = kill_at
    cmd = [sys.executable, "-m", "tactool", "convert", *map(str, logs), "--out", str(out), "-q", *flags]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if after_s is not None:
        try:
            proc.wait(after_s)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
    proc.wait()
    return proc.returncode


@pytest.fixture(scope="module")
def reference(logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    """An uninterrupted run through the CLI, and how long it took."""
    out = tmp_path_factory.mktemp("resume_ref") / "ds"
    t0 = time.perf_counter()
    assert _run(logs, out) == 0
    return out, time.perf_counter() - t0


def _content(root: Path) -> dict[str, Any]:
    """Every file of a dataset: bytes, or parsed JSON without the fields that record when and how fast, or
    for the episodes metadata a table whose video timestamps are rounded: lerobot's aggregation sums the
    offsets in another order when a dataset grew by appending, which changes their last bit."""
    files: dict[str, Any] = {}
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = str(f.relative_to(root))
        if rel.startswith("meta/episodes/"):
            files[rel] = episodes_meta(f)
        elif f.suffix == ".json":
            obj = json.loads(f.read_text())
            drop = VOLATILE["manifest.json"] if f.name == "manifest.json" else (
                VOLATILE["episode"] if "/tactool/episodes/" in rel else ())
            files[rel] = {k: v for k, v in obj.items() if k not in drop}
        else:
            files[rel] = f.read_bytes()
    return files


def assert_same_dataset(got: Path, want: Path) -> None:
    a, b = _content(got), _content(want)
    assert sorted(a) == sorted(b)
    for rel in a:
        assert a[rel] == b[rel], rel


def _check_killed_state(out: Path, ref: Path, lengths: dict[str, int]) -> None:
    """After a kill: the target is absent or whole; every kept episode is a dataset lerobot loads, whole."""
    from tactool.dataset.lerobot_compat import open_dataset

    if out.exists():
        assert_same_dataset(out, ref)
    shards = staging_dir(out) / "shards"
    for shard in sorted(shards.glob("[!.]*")) if shards.is_dir() else []:
        meta = json.loads((shard / SHARD_META).read_text())
        ds = open_dataset(shard)
        assert ds.num_episodes == 1
        assert ds.num_frames == lengths[Path(meta["record"]["source"]["path"]).name]
        assert ds[ds.num_frames - 1]["frame_index"].item() == ds.num_frames - 1


def _lengths(ref: Path) -> dict[str, int]:
    out = {}
    for f in (ref / "meta/tactool/episodes").glob("*.json"):
        rec = json.loads(f.read_text())
        out[Path(rec["source"]["path"]).name] = rec["length"]
    return out


@pytest.mark.parametrize("point", ["shard-written", "shard-kept:2", "merged", "swapped", "published"])
def test_kill_at_every_step_then_resume(logs: list[Path], reference: tuple[Path, float], tmp_path: Path,
                                        point: str) -> None:
    ref, _ = reference
    out = tmp_path / "ds"
    assert _run(logs, out, kill_at=point) == -signal.SIGKILL
    _check_killed_state(out, ref, _lengths(ref))
    if point == "published":  # only the clean-up was left: the dataset is complete
        assert _run(logs, out, "--resume") == 1 and not staging_dir(out).exists()
        assert_same_dataset(out, ref)
        return
    if list((staging_dir(out) / "shards").glob("[!.]*")):
        with pytest.raises(DatasetError, match="--resume"):  # the kept episodes are not thrown away
            convert(logs, out, ConvertOptions())
    convert(logs, out, ConvertOptions(resume=True))
    assert_same_dataset(out, ref)
    assert not staging_dir(out).exists()


def test_killed_at_random_moments(logs: list[Path], reference: tuple[Path, float], tmp_path: Path) -> None:
    """Kills spread over the whole run (stratified, seeded); each is resumed, the last resume is not killed."""
    ref, seconds = reference
    lengths = _lengths(ref)
    rng = random.Random(2026)
    n = 3
    for j in range(n):
        out = tmp_path / f"ds{j}"
        _run(logs, out, after_s=seconds * (j + rng.random()) / n)
        _check_killed_state(out, ref, lengths)
        if j == 0:  # a resume killed in its turn
            _run(logs, out, "--resume", after_s=seconds * (0.5 + 0.5 * rng.random()))
            _check_killed_state(out, ref, lengths)
        if not out.exists():
            convert(logs, out, ConvertOptions(resume=True))
        assert_same_dataset(out, ref)


def test_append_equals_one_run(logs: list[Path], reference: tuple[Path, float], tmp_path: Path) -> None:
    ref, _ = reference
    out = tmp_path / "ds"
    convert(logs[:2], out, ConvertOptions())
    res = convert([logs[0], logs[2]], out, ConvertOptions(append=True))
    assert [s["path"] for s in res.skipped] == [str(logs[0])] and "episode 0" in res.skipped[0]["reason"]
    assert len(res.episodes) == 1 and res.episodes[0]["episode_index"] == 2
    manifest = json.loads((out / "meta/tactool/manifest.json").read_text())
    assert manifest["history"][-1]["command"] == "convert --append" and manifest["history"][-1]["episodes"] == [2, 3]
    assert_same_dataset(out, ref)


def test_append_killed_while_swapping(logs: list[Path], reference: tuple[Path, float], tmp_path: Path) -> None:
    ref, _ = reference
    out = tmp_path / "ds"
    convert(logs[:2], out, ConvertOptions())
    before = _content(out)
    assert _run(logs[2:], out, "--append", kill_at="merged") == -signal.SIGKILL
    assert _content(out) == before  # still the dataset it was
    assert _run(logs[2:], out, "--append", "--resume", kill_at="swapped") == -signal.SIGKILL
    assert not out.exists()  # between the two renames: the old dataset waits in the staging folder
    convert(logs[2:], out, ConvertOptions(append=True, resume=True))
    assert_same_dataset(out, ref)


def test_append_refuses_other_settings(logs: list[Path], tmp_path: Path) -> None:
    from tactool.core.gate import GateParams

    out = tmp_path / "ds"
    convert(logs[:1], out, ConvertOptions())
    with pytest.raises(DatasetError, match=r"--append: .*gate"):
        convert(logs[1:2], out, ConvertOptions(append=True, writer=WriterOptions(gate=GateParams(m=0.01))))


class _StopAt(QuietProgress):
    """Ctrl-C in the middle of the second log."""

    def __init__(self) -> None:
        self.logs = 0

    def log_started(self, path: Path, index: int, total: int, frames: int) -> None:
        self.logs += 1

    def frame_done(self, done: int) -> None:
        if self.logs == 2 and done == 10:
            raise KeyboardInterrupt


def test_ctrl_c_keeps_finished_episodes(logs: list[Path], reference: tuple[Path, float], tmp_path: Path) -> None:
    ref, _ = reference
    out = tmp_path / "ds"
    with pytest.raises(Interrupted, match=r"1 finished episode\(s\) kept .* --resume") as err:
        convert(logs, out, ConvertOptions(), _StopAt())
    assert err.value.exit_code == 130
    assert not out.exists() and not list((staging_dir(out) / "shards").glob(".tmp-*"))
    with pytest.raises(DatasetError, match="other options"):
        convert(logs, out, ConvertOptions(resume=True, task="another task"))
    res = convert(logs, out, ConvertOptions(resume=True))
    assert res.resumed == 1 and len(res.episodes) == 3
    assert_same_dataset(out, ref)


def test_overwrite_discards_an_interrupted_run(logs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "ds"
    with pytest.raises(Interrupted):
        convert(logs, out, ConvertOptions(), _StopAt())
    res = convert(logs[2:], out, ConvertOptions(writer=WriterOptions(overwrite=True)))
    assert res.resumed == 0 and len(res.episodes) == 1 and not staging_dir(out).exists()


def test_shards_are_removed_with_nothing_left(logs: list[Path], tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    res = convert([bad], tmp_path / "ds", ConvertOptions())
    assert res.out is None and not staging_dir(tmp_path / "ds").exists()
