"""A run folder: what a trained model needs to be used again, and what a killed run needs to go on.

    RUN/config.json         model config, training options, encoder, text encoder, tactool version
    RUN/schema.json         the dataset features and tasks it was trained on
    RUN/normalization.json  state / action / latent mean and std
    RUN/model.safetensors   the latest weights (the task-text table included)
    RUN/losses.csv          one row per logged step, per loss term
    RUN/state/              weights, optimizer.pt, rng.pt and trainer.json (step) of the last checkpoint

Files are written to temporary names and renamed, and state/ is replaced as a whole, so a kill at any
moment leaves the last complete checkpoint for --resume.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from tactool.errors import TactoolError
from tactool.files import write_bytes, write_json
from tactool.model.config import WamConfig
from tactool.model.data import Normalizer
from tactool.model.diffusion import EDMDenoiser
from tactool.model.dit import WamDiT

CONFIG, SCHEMA, NORM, WEIGHTS, LOSSES, STATE = ("config.json", "schema.json", "normalization.json",
                                                "model.safetensors", "losses.csv", "state")


class RunError(TactoolError):
    """A run folder is missing, incomplete or does not fit what is asked of it."""


def save_weights(path: Path, model: torch.nn.Module) -> None:
    from safetensors.torch import save

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    write_bytes(path, save(state))


def save_run_meta(run: Path, config: dict[str, Any], schema: dict[str, Any], norm: Normalizer) -> None:
    run.mkdir(parents=True, exist_ok=True)
    write_json(run / CONFIG, config)
    write_json(run / SCHEMA, schema)
    write_json(run / NORM, norm.to_dict())


def save_state(run: Path, step: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
               rng: dict[str, torch.Tensor]) -> None:
    """Weights, optimizer and RNG states of `step` into a fresh folder that then replaces state/ by rename
    (a kill between the two renames leaves .state-old, which `load_state` falls back to); then the
    run's model.safetensors, the file users load."""
    new, old, cur = run / ".state-new", run / ".state-old", run / STATE
    shutil.rmtree(new, ignore_errors=True)
    new.mkdir(parents=True)
    save_weights(new / WEIGHTS, model)
    torch.save(optimizer.state_dict(), new / "optimizer.pt")
    torch.save(rng, new / "rng.pt")
    write_json(new / "trainer.json", {"step": step})
    shutil.rmtree(old, ignore_errors=True)
    if cur.exists():
        os.replace(cur, old)
    os.replace(new, cur)
    shutil.rmtree(old, ignore_errors=True)
    save_weights(run / WEIGHTS, model)


def _state_dir(run: Path) -> Path | None:
    for d in (run / STATE, run / ".state-old"):
        if (d / "trainer.json").is_file():
            return d
    return None


@dataclass
class Run:
    path: Path
    config: dict[str, Any]
    schema: dict[str, Any]
    norm: Normalizer
    model_config: WamConfig

    @property
    def step(self) -> int:
        st = _state_dir(self.path)
        return int(json.loads((st / "trainer.json").read_text())["step"]) if st is not None else 0


def open_run(path: Path | str) -> Run:
    run = Path(path)
    missing = [n for n in (CONFIG, SCHEMA, NORM, WEIGHTS) if not (run / n).is_file()]
    if missing:
        what = "is not a tactool training run" if len(missing) == 4 else "is incomplete"
        raise RunError(f"{run}: {what} (no {', '.join(missing)})")
    try:
        config = json.loads((run / CONFIG).read_text())
        schema = json.loads((run / SCHEMA).read_text())
        norm = Normalizer.from_dict(json.loads((run / NORM).read_text()))
        cfg = WamConfig.from_dict(config["model"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise RunError(f"{run}: cannot read the run's config: {err}") from err
    return Run(run, config, schema, norm, cfg)


def build_model(cfg: WamConfig, text_table: torch.Tensor | None) -> EDMDenoiser:
    return EDMDenoiser(WamDiT(cfg, text_table))


def load_model(run: Run, device: str | torch.device = "cpu") -> EDMDenoiser:
    """The denoiser of a run with its latest weights, in eval mode."""
    from safetensors.torch import load_file

    state = load_file(str(run.path / WEIGHTS))
    table = state.get("net.text_table")
    model = build_model(run.model_config, table)
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise RunError(f"{run.path / WEIGHTS}: does not fit the config in {run.path / CONFIG}: {err}") from err
    return model.to(device).eval()


def load_state(run: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer
               ) -> tuple[int, dict[str, torch.Tensor]]:
    """Weights and optimizer of the last complete checkpoint; (its step, RNG states)."""
    from safetensors.torch import load_file

    st = _state_dir(run)
    if st is None:
        raise RunError(f"{run}: nothing to resume (no {STATE}/trainer.json)")
    step = int(json.loads((st / "trainer.json").read_text())["step"])
    model.load_state_dict(load_file(str(st / WEIGHTS)))
    optimizer.load_state_dict(torch.load(st / "optimizer.pt", weights_only=True))
    rng: dict[str, torch.Tensor] = torch.load(st / "rng.pt", weights_only=True)
    return step, rng


def clear_run(run: Path) -> None:
    for name in (CONFIG, SCHEMA, NORM, WEIGHTS, LOSSES):
        (run / name).unlink(missing_ok=True)
    for d in (STATE, ".state-new", ".state-old"):
        shutil.rmtree(run / d, ignore_errors=True)
