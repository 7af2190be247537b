"""What makes a tactool dataset fit lerobot's own tools: one stored image size, contact in the state, the
dataset named by a repo id where lerobot looks for it, `convert --dry-run`, one episode syntax, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.core.imaging import fit_frame, parse_size
from tactool.core.selection import parse_episodes
from tactool.dataset.frames import episode_frames
from tactool.dataset.meta import episodes_table
from tactool.dataset.reader import read_columns
from tests.helpers import run_tactool

runner = CliRunner()


def test_fit_frame_pads_or_crops_keeping_the_aspect_ratio() -> None:
    frame = np.full((60, 120, 3), 200, np.uint8)
    padded = fit_frame(frame, (64, 64), "pad")
    assert padded.shape == (64, 64, 3)
    rows = np.flatnonzero(padded[:, 32, 0])  # the picture is 32 rows high, centred, black above and below
    assert rows[0] == 16 and rows[-1] == 47 and padded[0].max() == 0
    cropped = fit_frame(frame, (64, 64), "crop")
    assert cropped.shape == (64, 64, 3) and cropped.min() == 200  # covers it all: no border
    assert fit_frame(frame, (60, 120)) is frame
    assert parse_size("240x320") == (240, 320)
    for bad in ("240", "0x5", "ax3"):
        with pytest.raises(ValueError, match="HEIGHTxWIDTH"):
            parse_size(bad)


def test_one_episode_syntax() -> None:
    assert parse_episodes("0,3,5-9") == [0, 3, 5, 6, 7, 8, 9]
    assert parse_episodes("2:5,4") == [2, 3, 4]
    for bad in ("0,x", "5-3", "", "3:3"):
        with pytest.raises(ValueError):
            parse_episodes(bad)
    r = runner.invoke(app, ["validate", "nowhere", "--episodes", "1-x"])
    assert r.exit_code == 2 and "'1-x'" in r.output


@pytest.mark.slow
def test_image_size_and_state_with(small_logs: list[Path], lossless_dataset: Path, tmp_path: Path) -> None:
    """Every view stored at 48x64, the gate from the raw frames: the state is the lossless dataset's with its
    gate and rho appended, and the PNG tactile frames are exactly its frames fitted to the size."""
    out = tmp_path / "ds"
    p = run_tactool("convert", str(small_logs[0]), "--out", str(out), "--tactile-storage", "image",
                    "--image-size", "48x64", "--image-fit", "pad", "--state-with", "gate,rho", "--json", "-q")
    assert p.returncode == 0, p.stderr
    info = json.loads((out / "meta/info.json").read_text())
    images = {k: f for k, f in info["features"].items() if f["dtype"] in ("video", "image")}
    assert len(images) == 4 and all(tuple(f["shape"]) == (48, 64, 3) for f in images.values())
    names = info["features"]["observation.state"]["names"]
    assert names[-2:] == ["contact_gate", "contact_rho"]
    man = json.loads((out / "meta/tactool/manifest.json").read_text())
    assert man["images"]["size"] == [48, 64] and man["images"]["fit"] == "pad" and man["state_with"] == ["gate", "rho"]
    assert man["state_names"] == names

    keys = ["observation.state", "observation.contact.gate", "observation.contact.rho"]
    got, ref = read_columns(out, keys), read_columns(lossless_dataset, keys, [0])
    np.testing.assert_array_equal(got["observation.state"][:, :-2], ref["observation.state"])
    np.testing.assert_array_equal(got["observation.state"][:, -2], ref["observation.contact.gate"].reshape(-1))
    np.testing.assert_array_equal(got["observation.state"][:, -1], ref["observation.contact.rho"].reshape(-1))
    np.testing.assert_array_equal(got["observation.contact.gate"], ref["observation.contact.gate"])
    key = "observation.tactile.left"
    mine = list(episode_frames(out, key, episodes_table(out)[0]))
    raw = list(episode_frames(lossless_dataset, key, episodes_table(lossless_dataset)[0]))
    assert len(mine) == len(raw)
    for a, b in zip(mine, raw, strict=True):
        np.testing.assert_array_equal(a, fit_frame(b, (48, 64), "pad"))


def test_state_with_needs_its_source(small_logs: list[Path], tmp_path: Path) -> None:
    r = runner.invoke(app, ["convert", str(small_logs[0]), "--out", str(tmp_path / "ds"), "--state-with", "wrench",
                            "-q"])
    said = " ".join(r.output.split())  # the log is rejected, naming what it lacks; nothing is written
    assert r.exit_code == 1 and "--state-with wrench" in said and "observation.wrench" in said, r.output
    assert not (tmp_path / "ds").exists()
    r = runner.invoke(app, ["convert", str(small_logs[0]), "--out", str(tmp_path / "ds"), "--state-with", "force"])
    assert r.exit_code == 2 and "force" in r.output


def test_dry_run_writes_nothing(small_logs: list[Path], tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log")
    out = tmp_path / "ds"
    r = runner.invoke(app, ["convert", str(small_logs[0]), str(bad), "--out", str(out), "--dry-run", "--json"])
    assert r.exit_code == 3, r.output  # one log would be rejected, the other converted
    plan = json.loads(r.stdout)
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]
    assert plan["would_convert"] == 1 and plan["would_reject"] == 1 and plan["target"] == "would be created"
    good = plan["logs"][0]
    assert good["features"]["observation.tactile.left"] == "/xense/left/rectify"
    assert set(good["features"]) == {"observation.images.third_person", "observation.images.wrist",
                                     "observation.tactile.left", "observation.tactile.right"}
    assert good["frames_about"] > 100 and good["task"] and "mapping" in good
    assert "bad.mcap" in plan["logs"][1]["error"]


def test_repo_id_resolves_where_lerobot_looks(small_dataset: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    from tactool.dataset import location

    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "home"))
    import lerobot.utils.constants as constants

    assert location.lerobot_home() == importlib.reload(constants).HF_LEROBOT_HOME
    monkeypatch.delenv("HF_LEROBOT_HOME")
    assert location.lerobot_home() == importlib.reload(constants).HF_LEROBOT_HOME
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "home"))
    importlib.reload(constants)

    r = runner.invoke(app, ["stats", "--repo-id", "me/peel", "--out", str(tmp_path / "r")])
    assert r.exit_code == 1 and "me/peel" in str(r.exception) and str(tmp_path / "home" / "me" / "peel") in str(
        r.exception)
    r = runner.invoke(app, ["stats", str(small_dataset), "--repo-id", "me/peel", "--out", str(tmp_path / "r")])
    assert r.exit_code == 2
    r = runner.invoke(app, ["stats", "--repo-id", "not a repo", "--out", str(tmp_path / "r")])
    assert r.exit_code == 2 and "USER/NAME" in r.output
    r = runner.invoke(app, ["stats", "--repo-id", "me/peel", "--root", str(small_dataset), "--out",
                            str(tmp_path / "r"), "--no-report", "--json", "-q"])
    assert r.exit_code == 0, r.output


@pytest.mark.slow
def test_convert_repo_id_is_what_lerobot_train_finds(small_logs: list[Path], tmp_path: Path) -> None:
    """--repo-id without --out writes into $HF_LEROBOT_HOME/USER/NAME, and lerobot opens it by that id alone."""
    import os
    import subprocess
    import sys

    home = tmp_path / "home"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(home)}
    p = subprocess.run([sys.executable, "-m", "tactool", "convert", str(small_logs[1]), "--repo-id", "lab/peel",
                        "-q"], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    root = home / "lab" / "peel"
    man = json.loads((root / "meta/tactool/manifest.json").read_text())
    assert man["repo_id"] == "lab/peel"
    code = ("from lerobot.datasets.lerobot_dataset import LeRobotDataset; d = LeRobotDataset('lab/peel'); "
            "print(d.root, d.num_episodes)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == [str(root), "1"]
    p = subprocess.run([sys.executable, "-m", "tactool", "convert", str(small_logs[1]), "--repo-id", "lab/peel",
                        "-q"], capture_output=True, text=True, env=env)
    assert p.returncode == 1 and "already exists" in p.stderr  # never overwritten without --overwrite


def test_exit_code_table_is_documented() -> None:
    from tactool import errors

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    for code in errors.EXIT_CODES:
        assert f"| {code} |" in readme, f"exit status {code} is not in README's table"


@pytest.mark.slow
def test_regate_keeps_the_state_in_step(small_logs: list[Path], tmp_path: Path) -> None:
    """`tactool gate` with other parameters on a dataset whose state carries the gate rewrites both."""
    src = tmp_path / "ds"
    r = runner.invoke(app, ["convert", str(small_logs[2]), "--out", str(src), "--tactile-storage", "image",
                            "--state-with", "rho,gate", "-q"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["gate", str(src), "--out", str(tmp_path / "g"), "--m", "0.004", "--json", "-q"])
    assert r.exit_code == 0, r.output
    keys = ["observation.state", "observation.contact.gate", "observation.contact.rho"]
    old, new = read_columns(src, keys), read_columns(tmp_path / "g", keys)
    assert not np.array_equal(old["observation.contact.gate"], new["observation.contact.gate"])
    np.testing.assert_array_equal(new["observation.state"][:, -1], new["observation.contact.gate"].reshape(-1))
    np.testing.assert_array_equal(new["observation.state"][:, -2], new["observation.contact.rho"].reshape(-1))
    np.testing.assert_array_equal(new["observation.state"][:, :-2], old["observation.state"][:, :-2])


def test_short_flags_mean_one_thing() -> None:
    """Every short flag stands for the same long option in every command (-e is always --episodes)."""
    from typing import Any

    import typer.main

    meaning: dict[str, set[str]] = {}

    def walk(cmd: Any) -> None:
        for p in cmd.params:
            if getattr(p, "param_type_name", "") == "option":
                longs = [o for o in p.opts if o.startswith("--")]
                for short in (o for o in p.opts if len(o) == 2):
                    meaning.setdefault(short, set()).add(longs[0])
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)

    walk(typer.main.get_command(app))
    assert meaning["-e"] == {"--episodes"} and meaning["-o"] == {"--out"}
    assert {k: v for k, v in meaning.items() if len(v) > 1} == {}


def test_every_file_is_readable_by_others(small_dataset: Path) -> None:
    """A dataset on a shared filesystem: lerobot's video concatenation writes 0600 files; tactool gives them the
    mode every other file gets."""
    from tactool.files import default_mode

    modes = {f.relative_to(small_dataset).as_posix(): f.stat().st_mode & 0o777
             for f in small_dataset.rglob("*") if f.is_file()}
    assert any(k.endswith(".mp4") for k in modes)
    assert {k: oct(m) for k, m in modes.items() if m != default_mode()} == {}
