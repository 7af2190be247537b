"""Stock lerobot policies trained on tactool datasets through lerobot's own entry points, offline, on the CPU.

`lerobot-train` (the console script of the installed lerobot) trains ACT and Diffusion Policy for a few steps;
Diffusion needs every view at one size (`tactool convert --image-size`) and refuses a dataset without it.
`make_dataset` is called the way `lerobot-train` calls it, with `--dataset.episodes` taken from
`tactool curate split`. docs/TRAINING.md has the same commands at the demo's sizes, their measured speed, and
what lerobot does to tactile views.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import run_tactool

LEROBOT_TRAIN = Path(sys.executable).parent / "lerobot-train"
SIZE = (64, 64)  # --image-size of the sized dataset
CROP = (56, 56)  # Diffusion's random crop; must fit SIZE
BATCH = 2
STEPS = 3
TRAIN_TIMEOUT_S = 1800  # a shared 2-core machine under load; a run here took 30 to 65 s

# Small models: the flags are lerobot's own; the defaults are the papers' sizes.
ACT_FLAGS = ["--policy.type=act", "--policy.dim_model=64", "--policy.n_heads=2", "--policy.dim_feedforward=128",
             "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1", "--policy.chunk_size=10",
             "--policy.n_action_steps=10"]
DIFFUSION_FLAGS = ["--policy.type=diffusion", "--policy.n_obs_steps=2", "--policy.horizon=8",
                   "--policy.n_action_steps=4", "--policy.drop_n_last_frames=3", "--policy.down_dims=[32,64]",
                   "--policy.diffusion_step_embed_dim=32", "--policy.spatial_softmax_num_keypoints=8",
                   f"--policy.crop_shape=[{CROP[0]},{CROP[1]}]"]
COMMON_FLAGS = ["--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
                f"--batch_size={BATCH}", "--num_workers=0", "--log_freq=1", "--wandb.enable=false", "--seed=0"]
SHAPES_REFUSAL = "we expect all image shapes to match"
VIEWS = ("observation.images.third_person", "observation.images.wrist", "observation.tactile.left",
         "observation.tactile.right")


@dataclass(frozen=True)
class Datasets:
    sized: Path  # --image-size 64x64 --state-with gate,rho, then `tactool curate split --val 0.34`
    raw: Path  # convert's defaults: each view at its recorded size
    train: list[int]  # the split's train episodes
    val: list[int]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Datasets:
    """3 synthetic episodes of 2 s at scale 0.25 (cameras 120x160, tactile 175x100, HxW), converted twice."""
    from tactool.synth import SynthConfig, write_logs

    root = tmp_path_factory.mktemp("lerobot_train")
    logs = root / "logs"
    write_logs(logs, SynthConfig(format="mcap", episodes=3, seconds=2.0, task="mixed", scale=0.25, seed=0))
    converted, sized, raw = root / "converted", root / "sized", root / "raw"
    for args in (["convert", str(logs), "--out", str(converted), "--image-size", f"{SIZE[0]}x{SIZE[1]}",
                  "--state-with", "gate,rho", "-q"],
                 ["convert", str(logs), "--out", str(raw), "-q"]):
        r = run_tactool(*args)
        assert r.returncode == 0, r.stdout + r.stderr
    r = run_tactool("curate", "split", str(converted), "--out", str(sized), "--val", "0.34", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    splits = json.loads(r.stdout)["splits"]
    assert len(splits["train"]) == 2 and len(splits["val"]) == 1, splits
    return Datasets(sized, raw, [int(e) for e in splits["train"]], [int(e) for e in splits["val"]])


@dataclass(frozen=True)
class Run:
    returncode: int
    output: str  # stdout and stderr together, as a terminal shows them
    wall_s: float
    step_s: dict[int, float]  # logged step -> updt_s + data_s of that step (lerobot's own timing)

    def steps_per_s(self) -> float:
        """Training steps per second over the logged steps after the first (which warms up)."""
        timed = [s for step, s in sorted(self.step_s.items()) if step > 1]
        assert timed, self.output[-3000:]
        return len(timed) / sum(timed)


STEP_LINE = re.compile(r"step:(\d+) .*?updt_s:([\d.]+) data_s:([\d.]+)")


def train_env(tmp: Path) -> dict[str, str]:
    """Offline, with empty caches: any download attempt fails instead of reaching the network or a cache."""
    env = {k: v for k, v in os.environ.items() if not k.lower().endswith("_proxy")}
    return {**env, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1",
            "HF_LEROBOT_HOME": str(tmp / "lerobot-home"), "HF_HOME": str(tmp / "hf-home"),
            "TORCH_HOME": str(tmp / "torch-home"), "WANDB_MODE": "disabled",
            "HTTP_PROXY": "http://127.0.0.1:9", "HTTPS_PROXY": "http://127.0.0.1:9", "NO_PROXY": ""}


def lerobot_train(ds: Path, out: Path, tmp: Path, flags: Sequence[str], *, steps: int = STEPS) -> Run:
    args = [str(LEROBOT_TRAIN), *flags, *COMMON_FLAGS, f"--dataset.repo_id=local/{ds.name}",
            f"--dataset.root={ds}", f"--steps={steps}", f"--save_freq={steps}", f"--output_dir={out}"]
    t0 = time.perf_counter()
    proc = subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False,
                          env=train_env(tmp), timeout=TRAIN_TIMEOUT_S)
    wall = time.perf_counter() - t0
    step_s = {int(m[1]): float(m[2]) + float(m[3]) for m in STEP_LINE.finditer(proc.stdout)}
    return Run(proc.returncode, proc.stdout, wall, step_s)


def checkpoint(out: Path, steps: int) -> Path:
    return out / "checkpoints" / f"{steps:06d}" / "pretrained_model"


def assert_trained(run: Run, out: Path, steps: int) -> dict[str, Any]:
    """Exit 0, every step logged, the last checkpoint written; returns the checkpoint's policy config."""
    assert run.returncode == 0, run.output[-5000:]
    assert sorted(run.step_s) == list(range(1, steps + 1)), run.output[-3000:]
    assert "End of training" in run.output
    model = checkpoint(out, steps)
    assert (model / "model.safetensors").is_file() and (out / "checkpoints" / "last").exists()
    config: dict[str, Any] = json.loads((model / "config.json").read_text())
    return config


def report(capsys: pytest.CaptureFixture[str], policy: str, ds: Path, run: Run) -> None:
    with capsys.disabled():
        print(f"\n{policy} on {ds.name} ({SIZE[0]}x{SIZE[1]} views, batch {BATCH}, CPU): "
              f"{run.steps_per_s():.3f} steps/s (lerobot's updt_s + data_s, steps 2..{max(run.step_s)}), "
              f"lerobot-train wall {run.wall_s:.0f} s, load average {os.getloadavg()[0]:.1f}")


@pytest.mark.slow
def test_act_trains_with_lerobot_train_on_the_train_split(tiny: Datasets, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "act"
    episodes = f"--dataset.episodes=[{','.join(map(str, tiny.train))}]"
    run = lerobot_train(tiny.sized, out, tmp_path, [*ACT_FLAGS, episodes])
    config = assert_trained(run, out, STEPS)
    assert f"dataset.num_episodes={len(tiny.train)}" in run.output
    assert config["type"] == "act" and config["pretrained_backbone_weights"] is None
    assert set(VIEWS) <= set(config["input_features"])  # the tactile views are inputs of the policy
    report(capsys, "ACT", tiny.sized, run)


@pytest.mark.slow
def test_diffusion_trains_with_lerobot_train_on_one_image_size(tiny: Datasets, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "diffusion"
    run = lerobot_train(tiny.sized, out, tmp_path, DIFFUSION_FLAGS)
    config = assert_trained(run, out, STEPS)
    assert config["type"] == "diffusion" and list(config["crop_shape"]) == list(CROP)
    for key in VIEWS:
        assert config["input_features"][key]["shape"] == [3, *SIZE]
    names = json.loads((tiny.sized / "meta" / "info.json").read_text())["features"]["observation.state"]["names"]
    assert names[-2:] == ["contact_gate", "contact_rho"]  # --state-with: contact reaches the policy's state
    assert config["input_features"]["observation.state"]["shape"] == [len(names)]
    report(capsys, "Diffusion", tiny.sized, run)


@pytest.mark.slow
def test_diffusion_refuses_views_of_different_sizes(tiny: Datasets, tmp_path: Path) -> None:
    """Why `tactool convert --image-size` exists: the raw dataset's cameras are 120x160 and its tactile views
    175x100, and lerobot's Diffusion Policy wants one image shape."""
    out = tmp_path / "diffusion-raw"
    no_crop = [f for f in DIFFUSION_FLAGS if not f.startswith("--policy.crop_shape=")]  # the refusal is the shapes
    run = lerobot_train(tiny.raw, out, tmp_path, no_crop)
    assert run.returncode != 0
    line = next((ln for ln in run.output.splitlines() if SHAPES_REFUSAL in ln), None)
    assert line is not None, run.output[-5000:]
    assert "observation.tactile." in line
    assert not (out / "checkpoints").exists()


@pytest.fixture(scope="module")
def quiet_lerobot() -> Iterator[None]:
    from tactool.dataset import lerobot_compat

    lerobot_compat.video_backend()  # torchcodec is probed once, without its traceback
    yield


def pipeline_config(ds: Path, episodes: list[int] | None, **dataset: Any) -> Any:
    """What `lerobot-train --policy.type=diffusion ... --dataset.episodes=[...]` builds (TrainPipelineConfig)."""
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from tactool.dataset import lerobot_compat

    policy = DiffusionConfig(n_obs_steps=2, horizon=8, n_action_steps=4, drop_n_last_frames=3, down_dims=(32, 64),
                             crop_shape=CROP, pretrained_backbone_weights=None, device="cpu", push_to_hub=False)
    return TrainPipelineConfig(dataset=DatasetConfig(repo_id=f"local/{ds.name}", root=str(ds), episodes=episodes,
                                                     video_backend=lerobot_compat.video_backend(), **dataset),
                               policy=policy)


@pytest.mark.slow
def test_make_dataset_loads_the_split_with_the_policys_delta_timestamps(tiny: Datasets,
                                                                        quiet_lerobot: None) -> None:
    import torch
    from lerobot.datasets.factory import make_dataset
    from lerobot.utils.constants import IMAGENET_STATS

    from tactool.dataset.meta import splits

    train = splits(tiny.sized)["train"]  # what info.json says, as lerobot-train gets it in --dataset.episodes
    assert train == tiny.train
    cfg = pipeline_config(tiny.sized, train)
    ds = make_dataset(cfg)
    assert ds.episodes == train and ds.num_episodes == len(train)
    lengths = dict(zip(ds.meta.episodes["episode_index"], ds.meta.episodes["length"], strict=True))
    assert ds.num_frames == sum(lengths[e] for e in train)
    assert sorted(set(ds.hf_dataset.data.column("episode_index").to_pylist())) == train
    assert [int(ds[i]["episode_index"]) for i in (0, len(ds) - 1)] == [train[0], train[-1]]

    fps = ds.meta.fps
    policy = cfg.policy
    obs = [i / fps for i in policy.observation_delta_indices]
    assert obs == [-1 / fps, 0.0]
    expected = {k: obs for k in ds.meta.features if k.startswith("observation.")}
    expected["action"] = [i / fps for i in policy.action_delta_indices]
    assert len(expected["action"]) == policy.horizon
    assert ds.delta_timestamps == expected  # every observation.* key, the contact columns included

    item = ds[0]
    for key in VIEWS:
        assert item[key].shape == (2, 3, *SIZE) and item[key].dtype == torch.uint8  # return_uint8, as training
    assert item["action"].shape == (policy.horizon, 7) and item["action_is_pad"].shape == (policy.horizon,)
    assert item["observation.state"].shape == (2, 16)

    # use_imagenet_stats (true by default): every camera key, the tactile views included, gets ImageNet's stats.
    own = pipeline_config(tiny.sized, train, use_imagenet_stats=False)
    ds_own = make_dataset(own)
    for key in VIEWS:
        for stat in ("mean", "std"):
            assert torch.equal(ds.meta.stats[key][stat], torch.tensor(IMAGENET_STATS[stat]))
        assert not torch.allclose(torch.as_tensor(ds_own.meta.stats[key]["mean"]).float(),
                                  torch.tensor(IMAGENET_STATS["mean"]))


@pytest.mark.slow
def test_image_transforms_change_tactile_frames_and_their_rho(tiny: Datasets, quiet_lerobot: None) -> None:
    """--dataset.image_transforms.enable=true reaches every camera key that is not a depth map, so a colour
    jitter also scales the frame differences that rho measures."""
    import torch
    from lerobot.datasets.factory import make_dataset
    from lerobot.transforms import ImageTransformConfig, ImageTransformsConfig
    from torchvision.transforms.v2 import functional as F

    jitter = ImageTransformsConfig(enable=True, max_num_transforms=1, tfs={
        "brightness": ImageTransformConfig(weight=1.0, type="ColorJitter", kwargs={"brightness": (0.5, 0.5)})})
    plain = make_dataset(pipeline_config(tiny.sized, None, use_imagenet_stats=False))
    jittered = make_dataset(pipeline_config(tiny.sized, None, use_imagenet_stats=False,
                                            image_transforms=jitter))
    i = len(plain) // 2
    a, b = plain[i], jittered[i]
    for key in VIEWS:
        assert torch.equal(b[key], F.adjust_brightness(a[key], 0.5))

    def delta(frames: torch.Tensor) -> float:  # the gate's delta of the (t-1, t) pair, on uint8 frames
        return float((frames[1].float() - frames[0].float()).abs().mean() / 255)

    key = "observation.tactile.left"
    assert delta(a[key]) > 0
    assert delta(b[key]) == pytest.approx(0.5 * delta(a[key]), rel=0.1, abs=2 / 255)


AFFINE_ONLY = '{"affine": {"type": "RandomAffine", "kwargs": {"degrees": [-5.0, 5.0], "translate": [0.05, 0.05]}}}'


@pytest.mark.slow  # importing lerobot's policies and training config alone takes ~20 s of CPU
def test_lerobot_train_flags_parse_as_documented() -> None:
    """The flag forms docs/TRAINING.md and these tests use: `null` for None, `[a,b]` for lists and tuples, JSON
    objects for --rename_map and for a restricted set of image transforms."""
    import draccus
    import lerobot.policies  # noqa: F401  (registers the policy types)
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.transforms import ImageTransforms

    cfg = draccus.parse(config_class=TrainPipelineConfig, args=[
        *DIFFUSION_FLAGS, *COMMON_FLAGS, "--dataset.repo_id=local/peel", "--dataset.root=/data/peel",
        "--dataset.episodes=[0,2,5]", "--dataset.use_imagenet_stats=false", "--dataset.image_transforms.enable=true",
        f"--dataset.image_transforms.tfs={AFFINE_ONLY}",
        '--rename_map={"observation.tactile.left": "observation.images.camera3"}', "--steps=3"])
    assert cfg.policy is not None and cfg.policy.type == "diffusion"
    assert cfg.policy.pretrained_backbone_weights is None
    assert tuple(cfg.policy.crop_shape) == CROP and tuple(cfg.policy.down_dims) == (32, 64)
    assert cfg.dataset.episodes == [0, 2, 5] and cfg.dataset.use_imagenet_stats is False
    assert cfg.dataset.root == "/data/peel" and cfg.num_workers == 0 and cfg.wandb.enable is False
    assert list(ImageTransforms(cfg.dataset.image_transforms).transforms) == ["affine"]
    assert cfg.rename_map == {"observation.tactile.left": "observation.images.camera3"}
    spaced = draccus.parse(config_class=TrainPipelineConfig, args=[
        "--policy.type=act", "--dataset.repo_id=local/peel", "--dataset.episodes=[0, 2, 5]"])
    assert spaced.dataset.episodes == [0, 2, 5]
