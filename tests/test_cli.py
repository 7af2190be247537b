"""The command line as a user meets it: exit codes, one-line errors, --json, no tracebacks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tests.helpers import run_tactool

runner = CliRunner()


def test_help_lists_commands() -> None:
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    for cmd in ("synth", "convert", "inspect", "gate", "stats", "view", "latent", "tsne", "train", "demo"):
        assert cmd in res.output


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("cli") / "logs"
    res = runner.invoke(app, ["synth", str(d), "--format", "rosbag1", "--num-episodes", "2", "--seconds", "1.5",
                              "--scale", "0.25", "--quiet"])
    assert res.exit_code == 0, res.output
    return d


def test_inspect_log_json(logs: Path) -> None:
    res = runner.invoke(app, ["inspect", str(logs / "episode_000000.bag"), "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["format"] == "rosbag1"
    names = {t["name"] for t in rep["topics"]}
    assert "/xense/left/rectify" in names
    assert rep["mapping"]["roles"]["tactile_left"] == "/xense/left/rectify"


def test_suggest_mapping_round_trips(logs: Path, tmp_path: Path) -> None:
    mp = tmp_path / "rig.yaml"
    res = runner.invoke(app, ["inspect", str(logs / "episode_000000.bag"), "--suggest-mapping", str(mp)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "ds"
    res = runner.invoke(app, ["convert", str(logs / "episode_000000.bag"), "--out", str(out), "--mapping", str(mp),
                              "--task", "peel it", "--json", "--quiet"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["episodes"] == 1 and summary["rejected"] == []
    res = runner.invoke(app, ["inspect", str(out), "--json"])
    info = json.loads(res.stdout)
    assert info["tasks"] == ["peel it"] and info["episodes"] == 1
    assert 0 < info["gate"]["rho_median"] < 0.05


@pytest.mark.slow
def test_convert_errors_are_one_line(logs: Path, tmp_path: Path) -> None:
    bad = tmp_path / "garbage.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 100)
    out = tmp_path / "ds"
    p = run_tactool("convert", str(logs), str(bad), "--out", str(out), "--quiet")
    assert p.returncode == 3  # the good logs converted, the bad one rejected
    assert "Traceback" not in p.stderr and "torchcodec" not in p.stderr
    assert "garbage.bag" in p.stderr and "1 log(s) rejected" in p.stderr
    assert "wrote 2 episode(s)" in p.stdout
    # an existing dataset is not touched without --overwrite
    p = run_tactool("convert", str(logs), "--out", str(out))
    assert p.returncode == 1 and "already exists" in p.stderr and "Traceback" not in p.stderr
    p = run_tactool("inspect", str(tmp_path / "nope.bag"))
    assert p.returncode == 1 and "nope.bag" in p.stderr and "Traceback" not in p.stderr


def test_bad_mapping_file_names_key(logs: Path, tmp_path: Path) -> None:
    mp = tmp_path / "bad.yaml"
    mp.write_text("version: 1\nroles:\n  tactile_lft: /xense/left/rectify\n")
    p = run_tactool("convert", str(logs), "--out", str(tmp_path / "ds"), "--mapping", str(mp), "--quiet")
    assert p.returncode == 1
    assert "tactile_lft" in p.stderr and "tactile_left" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_demo(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    p = run_tactool("demo", "--out", str(out), "--num-episodes", "2", "--seconds", "1.5", "--scale", "0.25", "--json",
                    "--quiet")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""  # a clean terminal: no library chatter
    rep = json.loads(p.stdout)
    assert rep["episodes"] == 2 and Path(rep["dataset"]).is_dir()
    assert Path(rep["report"]).is_file() and (Path(rep["stats"]) / "gate_stats.json").is_file()
    assert Path(rep["recording"]).stat().st_size > 10_000
    assert Path(rep["tsne"]).is_file() and (Path(rep["tsne"]).parent / "separability.json").is_file()
    assert 0 <= rep["separability"]["latent"]["knn_accuracy"] <= 1
    wam = rep["world_model"]
    assert wam["steps"] == 60 and (Path(wam["run"]) / "model.safetensors").is_file()
    assert wam["eval"]["paper"]["block_runs_per_chunk"] == 2 and wam["eval"]["none"]["block_runs_per_chunk"] == 10
    assert wam["policy"]["chunk"] == "20x7" and wam["policy"]["decoded_future_tactile"]
    p = run_tactool("demo", "--out", str(out), "--num-episodes", "1", "--seconds", "1", "--scale", "0.25", "--quiet")
    assert p.returncode == 0, p.stderr
    other = tmp_path / "mine"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    p = run_tactool("demo", "--out", str(other))
    assert p.returncode == 1 and (other / "keep.txt").exists()


def test_refdata_errors_are_single_lines(refdata: Path) -> None:
    """A third-party message that spans lines (a whole message definition) still reads as one line."""
    bag = refdata / "ros2_rosbag2" / "rosbag2_tests" / "resources" / "mcap" / "bag_with_topics_and_service_events"
    if not bag.exists():
        pytest.skip("bag not in this refdata")
    p = run_tactool("inspect", str(bag))
    assert p.returncode == 1 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "bag_with_topics_and_service_events" in lines[0]


@pytest.mark.slow
def test_stats_cli(small_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "st"
    p = run_tactool("stats", str(small_dataset), "--out", str(out), "--sample", "3", "--seed", "2", "--format",
                    "png,pdf", "--json")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    rep = json.loads(p.stdout)
    assert rep["episodes"] == 4 and len(rep["gate"]["sample"]["episodes"]) == 3
    assert (out / "figures" / "gate_curve.pdf").read_bytes().startswith(b"%PDF")
    assert Path(rep["files"]["report.html"]).is_file()
    p = run_tactool("stats", str(small_dataset), "--out", str(out / "x"), "--format", "gif")
    assert p.returncode == 2 and "gif" in p.stderr and "Traceback" not in p.stderr
    p = run_tactool("stats", str(tmp_path / "nope"), "--out", str(out / "y"))
    assert p.returncode == 1 and "nope" in p.stderr and "Traceback" not in p.stderr
    p = run_tactool("stats", str(small_dataset), "--out", str(out / "z"), "--phase-on", "0.3", "--phase-off", "0.6")
    assert p.returncode != 0 and "off" in p.stderr


def test_exit_codes_usage_2_data_1(tmp_path: Path) -> None:
    """A malformed command line exits 2 with the usage; data that cannot be used exits 1 with one line."""
    for args, word in [(("convert", str(tmp_path), "--out", str(tmp_path / "ds"), "--action", "joint-prev"),
                        "joint-prev"),  # a bad choice
                       (("curate", "filter", str(tmp_path), "--out", str(tmp_path / "a"), "--in-place"),
                        "--in-place"),  # flags that contradict each other
                       (("validate", str(tmp_path), "--episodes", "0,x"), "0,x")]:  # a bad number
        p = run_tactool(*args)
        assert p.returncode == 2 and "Usage:" in p.stderr and word in p.stderr, (args, p.stderr)
        assert "Traceback" not in p.stderr
    nope = str(tmp_path / "nope")
    for args in [("validate", nope), ("stats", nope, "--out", str(tmp_path / "st"))]:
        p = run_tactool(*args)
        assert p.returncode == 1 and "Traceback" not in p.stderr, (args, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and "nope" in lines[0], (args, p.stderr)


def test_choices_are_the_librarys() -> None:
    from typing import get_args

    from tactool import choices, ingest
    from tactool.core import imaging, sync
    from tactool.dataset import schema
    from tactool.latent.encoders import ENCODER_NAMES
    from tactool.latent.tsne import BACKENDS

    assert choices.values(choices.ActionMode) == ingest.ACTION_MODES == get_args(ingest.ActionMode)
    assert get_args(choices.StampPolicy) == get_args(sync.StampPolicy)
    assert get_args(choices.TactileStorage) == get_args(schema.TactileStorage)
    assert get_args(choices.ImageFit) == get_args(imaging.Fit) == imaging.FITS
    assert get_args(choices.ImageFit) == get_args(imaging.Fit) == imaging.FITS
    assert choices.values(choices.EncoderName) == ENCODER_NAMES
    assert choices.values(choices.TsneBackend) == BACKENDS


def test_help_imports_no_heavy_library() -> None:
    import subprocess
    import sys

    code = ("import sys, typer.main; from tactool.cli import app; typer.main.get_command(app); "
            "print(sorted(m for m in ('numpy', 'torch', 'lerobot', 'rerun', 'cv2', 'pandas') if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr


def test_version_and_debug_before_or_after_the_command(tmp_path: Path) -> None:
    import tactool

    r = run_tactool("--version")
    assert r.returncode == 0 and r.stdout.startswith(f"tactool {tactool.__version__} (lerobot 0.6."), r.stdout
    missing = str(tmp_path / "nope")
    for args in (("--debug", "inspect", missing), ("inspect", missing, "--debug")):
        r = run_tactool(*args)
        assert r.returncode == 1 and "Traceback" in r.stderr and f"{missing}: no such file" in r.stderr
    r = run_tactool("inspect", missing)
    assert r.returncode == 1 and "Traceback" not in r.stderr
