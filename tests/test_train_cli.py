"""`tactool train` as a user runs it: a few steps on a synthetic dataset, --resume, refusals, and two
processes under torchrun (DDP over gloo on CPU)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tactool.model.checkpoint import open_run
from tests.helpers import run_tactool

pytestmark = pytest.mark.slow  # each test trains in fresh processes


def test_train_resume_and_refusals(small_dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    base = ("train", str(small_dataset), "--out", str(run), "--batch", "4", "--log-every", "2", "--side", "16")
    p = run_tactool(*base, "--steps", "4", "--json", "--quiet")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    rep = json.loads(p.stdout)
    assert rep["config"] == "vt-wam-bias-tiny" and rep["steps"] == 4 and rep["episodes"] == 4
    assert set(rep["final_losses"]) == {"total", "action", "image", "tactile", "state"}
    assert all(v > 0 for v in rep["final_losses"].values())
    rows = (run / "losses.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["2", "4"]
    assert open_run(run).step == 4

    p = run_tactool(*base, "--steps", "6", "--resume", "--json", "--quiet")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["resumed_from"] == 4 and open_run(run).step == 6

    p = run_tactool(*base, "--steps", "6")
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and "--resume" in p.stderr and "Traceback" not in p.stderr
    p = run_tactool(*base, "--steps", "8", "--resume", "--config", "visual-wam")
    assert p.returncode == 1 and "was trained with another model config" in p.stderr
    p = run_tactool("train", str(small_dataset), "--out", str(tmp_path / "x"), "--config", "wam")
    assert p.returncode == 2 and "unknown config 'wam'" in p.stderr
    p = run_tactool("train", str(tmp_path / "nothing"), "--out", str(tmp_path / "y"))
    assert p.returncode == 1 and "nothing" in p.stderr and "Traceback" not in p.stderr


def test_torchrun_two_processes(small_dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "ddp"
    p = run_tactool("--nproc_per_node", "2", "-m", "tactool", "train", str(small_dataset), "--out", str(run),
                    "--steps", "3", "--batch", "2", "--text", "learned", "--log-every", "1", "--json", "--quiet",
                    module=("torch.distributed.run", "--standalone"))
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads(p.stdout)  # one report: only rank 0 prints
    assert rep["steps"] == 3 and open_run(run).step == 3
    assert len((run / "losses.csv").read_text().splitlines()) == 4


def test_ablation_experiment_end_to_end(tmp_path: Path) -> None:
    """The command at a miniature size: it is the numbers of docs/EXPERIMENTS.md at full size."""
    out = tmp_path / "abl"
    p = run_tactool("experiment", "ablation", "--out", str(out), "--steps", "3", "--train-episodes", "2",
                    "--val-episodes", "1", "--seconds", "2", "--batch", "4", "--seeds", "0", "--json")
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout)
    assert [r["variant"] for r in res["rows"]] == ["visual-wam", "vt-wam", "vt-wam-bias"]
    assert [r["variant"] for r in res["per_seed"]] == ["visual-wam", "vt-wam", "vt-wam-bias"]
    assert all(r["val_episodes"] == [2] and r["action_mse"] > 0 for r in res["per_seed"])
    # NaN when no held-out chunk moves far enough in so short an episode
    assert all(math.isnan(r["direction_accuracy"]) or 0 <= r["direction_accuracy"] <= 1 for r in res["per_seed"])
    assert [(r["tactile"], r["bias"]) for r in res["rows"]] == [(False, False), (True, False), (True, True)]
    table = (out / "table.md").read_text()
    assert "Visuo-tactile WAM + Bias" in table and json.loads((out / "results.json").read_text()) == res


def test_ablation_summary_over_seeds() -> None:
    from tactool.model.experiment import summarise, table

    runs = [{"variant": "vt-wam", "seed": s, "tactile": True, "bias": False, "parameters": 10,
             "direction_accuracy": acc, "action_mse": mse, "position_mse": 1.0, "ee_y_mse": 1.0, "gripper_mse": 1.0,
             "contact_mse": None, "future_tactile_mse": 1.0, "final_loss": 1.0, "train_seconds": 5.0}
            for s, acc, mse in ((0, 0.6, 2.0), (1, 0.8, 4.0))]
    row = summarise(runs, ("vt-wam",))[0]
    assert row["seeds"] == [0, 1] and row["direction_accuracy"] == pytest.approx(0.7)
    assert row["direction_accuracy_std"] == pytest.approx(0.1) and row["action_mse"] == pytest.approx(3.0)
    assert row["contact_mse"] is None
    assert "| Visuo-tactile WAM | yes | no | 70.0 ± 10.0 |" in table([row])
