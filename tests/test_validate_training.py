"""`tactool validate --for-training POLICY`: lerobot's own config checks and what the policies' modeling code
needs, on tactool's dataset (views of different sizes) and on datasets written by lerobot's own writer."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.validate import Problem, training, validate
from tests.helpers import lerobot_dataset

runner = CliRunner()
VIEWS = ("observation.images.front", "observation.images.side")


def _equal_views(root: Path, state_dim: int) -> Path:
    """Two episodes written by lerobot's LeRobotDataset: two 48x64 views, a state, an action and a task."""
    image = {"dtype": "image", "shape": (48, 64, 3), "names": ["height", "width", "channels"]}
    features = {**{k: image for k in VIEWS},
                "observation.state": {"dtype": "float32", "shape": (state_dim,),
                                      "names": [f"s{i}" for i in range(state_dim)]},
                "action": {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "grip"]}}
    rng = np.random.default_rng(3)

    def frame(_: int) -> dict[str, Any]:
        return {**{k: rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for k in VIEWS},
                "observation.state": rng.normal(size=state_dim).astype(np.float32),
                "action": rng.normal(size=4).astype(np.float32), "task": "reach the cup"}

    return lerobot_dataset(root, features, (12, 10), frame, repo_id="local/views", fps=30, use_videos=False)


@pytest.fixture(scope="module")
def views(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _equal_views(tmp_path_factory.mktemp("views") / "ds", 6)


@pytest.fixture(scope="module")
def wide_state(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _equal_views(tmp_path_factory.mktemp("wide") / "ds", 40)


def _training(problems: list[Problem], policy: str) -> list[Problem]:
    return [p for p in problems if p.check == f"training.{policy}"]


def test_tactool_dataset_refused_for_diffusion_accepted_for_act(small_dataset: Path) -> None:
    report = validate(small_dataset, videos=False, gate=False, for_training=["act", "diffusion"])
    assert {"training.act", "training.diffusion"} <= set(report.checked)
    assert _training(report.problems, "act") == []
    (p,) = _training(report.problems, "diffusion")
    assert p.level == "error" and p.file == "meta/info.json" and p.key is not None and p.key.startswith("observation.")
    assert "diffusion: lerobot's DiffusionConfig.validate_features() refuses it" in p.message
    assert "but we expect all image shapes to match" in p.message
    shapes = json.loads((small_dataset / "meta/info.json").read_text())["features"]
    for key in ("observation.images.wrist", "observation.tactile.left"):  # every view's size is listed
        h, w = shapes[key]["shape"][:2]
        assert f"{key} {h}x{w}" in p.message
    assert "--image-size HxW" in p.message and "`tactool curate resize --size HxW`" in p.message
    assert [q for q in report.problems if not q.check.startswith("training.")] == []


def test_equal_views_accepted_for_diffusion_and_the_vlas(views: Path) -> None:
    report = validate(views, videos=False, gate=False, for_training=["diffusion", "smolvla", "pi0", "act"])
    assert [p.message for p in report.problems] == []
    assert {f"training.{p}" for p in training.POLICIES} <= set(report.checked)


def test_state_wider_than_pi0_takes_is_refused(wide_state: Path) -> None:
    res = runner.invoke(app, ["validate", str(wide_state), "--no-videos", "--no-gate", "--json",
                              "--for-training", "pi0,act", "--for-training", "smolvla"])
    assert res.exit_code == 1, res.output
    out = json.loads(res.stdout)
    assert out["for_training"] == ["pi0", "act", "smolvla"]
    errors = [p for p in out["problems"] if p["level"] == "error"]
    assert {p["check"] for p in errors} == {"training.pi0", "training.smolvla"}
    (pi0,) = [p for p in errors if p["check"] == "training.pi0"]
    assert pi0["key"] == "observation.state"
    assert "pi0: 40 dimensions, PI0Config.max_state_dim is 32" in pi0["message"]
    assert "--policy.max_state_dim=40" in pi0["message"]


def test_unknown_policy_is_a_usage_error(views: Path) -> None:
    res = runner.invoke(app, ["validate", str(views), "--for-training", "act,bc"])
    assert res.exit_code == 2 and "bc" in res.output
    with pytest.raises(ValueError, match="bc"):
        validate(views, for_training=["bc"])


def test_act_needs_an_image_or_the_environment_state(tmp_path: Path, views: Path) -> None:
    root = Path(shutil.copytree(views, tmp_path / "ds"))
    info = json.loads((root / "meta/info.json").read_text())
    for key in VIEWS:
        del info["features"][key]
    del info["features"]["observation.state"]
    (root / "meta/info.json").write_text(json.dumps(info, indent=1))
    report = validate(root, videos=False, gate=False, for_training=["act", "diffusion", "pi0"])
    (act,) = _training(report.problems, "act")
    assert "You must provide at least one image or the environment state" in act.message
    diffusion = {p.key: p.message for p in _training(report.problems, "diffusion")}
    assert "at least one image" in diffusion[None] and "conditions its denoiser" in diffusion["observation.state"]
    pi0 = " ".join(p.message for p in _training(report.problems, "pi0"))
    assert "no observation.state" in pi0 and "no image feature" in pi0


def test_without_lerobot_config_the_same_rules_apply(monkeypatch: pytest.MonkeyPatch, small_dataset: Path) -> None:
    """Should lerobot's config class not build, tactool's reading of it refuses the same dataset, in its words."""
    monkeypatch.setattr(training, "build_config", lambda policy: (None, "OSError: offline"))
    report = validate(small_dataset, videos=False, gate=False, for_training=["diffusion", "act"])
    (p,) = _training(report.problems, "diffusion")
    assert "(as tactool reads lerobot 0.6.1) refuses it" in p.message and "all image shapes to match" in p.message
    assert any(s.check == "training.diffusion" and "OSError: offline" in s.reason for s in report.skipped)
    assert _training(report.problems, "act") == []


def test_fallback_defaults_are_lerobots() -> None:
    for policy, defaults in training.DEFAULTS.items():
        cfg, why = training.build_config(policy)
        assert why is None and type(cfg).__name__ == training.CONFIG_CLASS[policy]
        for name, value in defaults.items():
            got = getattr(cfg, name)
            if name == "normalization_mapping":
                got = {k: v.value for k, v in got.items()}
            assert got == value, (policy, name)


def test_cli_lists_the_policies_validate_knows() -> None:
    from tactool.cli.validate import POLICIES

    assert POLICIES == training.POLICIES
