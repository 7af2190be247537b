"""`TactilePolicy`: a trained run as a robot policy. `predict(observation)` takes the raw frames of one
control step and returns the action chunk (H x A, in the dataset's units) with the predicted future
camera and tactile latents (decoded to images where the encoder can decode).

The gate g_t is computed online from the previous and the current tactile frames with the same code as
ingest (tactool.core.gate.GateState, the dataset's gate parameters and resolution), so the model sees at run
time what it was trained on. The policy keeps that tactile history itself; `reset()` starts an episode.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from tactool.core.roles import is_tactile_key
from tactool.errors import TactoolError
from tactool.model import checkpoint as ck
from tactool.model.data import STATE, VIEW_KEYS
from tactool.model.dit import Context
from tactool.model.sample import SampleOptions, StepCache, sample
from tactool.model.train import EncoderSpec, resolve_device

F32 = npt.NDArray[np.float32]


class ObservationError(TactoolError, ValueError):
    """An observation does not fit the schema the policy was trained on."""


@dataclass
class Prediction:
    action: F32  # (H, A), the dataset's units
    future_image: F32  # (2, C, h, w) normalised latents: third_person, wrist at t+H
    future_tactile: F32 | None  # (2, C, h, w): left, right at t+H
    future_state: F32  # (S,), the dataset's units
    gate: float
    rho: float
    future_image_rgb: npt.NDArray[np.uint8] | None = None  # (2, size, size, 3) where the encoder decodes
    future_tactile_rgb: npt.NDArray[np.uint8] | None = None


def gate_state_for(schema: Mapping[str, Any]) -> Any:
    """A GateState with the gate parameters and resolution the training dataset was gated with."""
    from tactool.core.gate import GateParams, GateState
    from tactool.dataset import meta

    where = Path(str(schema.get("dataset", "run")))
    return GateState(meta.gate_params(dict(schema), where) or GateParams(), resize=meta.gate_resize(dict(schema)))


class TactilePolicy:
    def __init__(self, run: ck.Run, device: str = "auto", sample_options: SampleOptions = SampleOptions(),
                 cache: StepCache | None = None) -> None:
        self.run = run
        self.device = resolve_device(device)
        self.model = ck.load_model(run, self.device)
        self.cfg = run.model_config
        enc = run.config["encoder"]
        self.encoder = EncoderSpec.from_config(enc).make(self.device if self.device.startswith("cuda") else "cpu")
        if self.encoder.key != enc.get("key"):
            raise TactoolError(f"{run.path}: the encoder now gives key {self.encoder.key}, the run was trained "
                               f"with {enc.get('key')} (other weights or settings?)")
        self.tasks: list[str] = list(run.schema.get("tasks") or [])
        self.options = sample_options
        self.cache = cache if cache is not None else StepCache()
        self._state_dim = self.cfg.state_dim
        self._gate = gate_state_for(run.schema)
        self._text: dict[str, torch.Tensor] = {}

    @classmethod
    def from_run(cls, run: Path | str, device: str = "auto", sample_options: SampleOptions = SampleOptions(),
                 cache: StepCache | None = None) -> TactilePolicy:
        return cls(ck.open_run(run), device, sample_options, cache)

    def reset(self) -> None:
        """A new episode: the next tactile frames have no predecessor (rho 0)."""
        self._gate = gate_state_for(self.run.schema)

    # -- observation checks --------------------------------------------------------------------------------
    def _frame(self, obs: Mapping[str, Any], key: str) -> npt.NDArray[np.uint8]:
        if key not in obs:
            raise ObservationError(f"observation has no {key} (needs {', '.join(self.required_keys)})")
        arr = np.asarray(obs[key])
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise ObservationError(f"observation {key} must be a uint8 (H, W, 3) RGB frame, got {arr.dtype} "
                                   f"{arr.shape}")
        return arr

    @property
    def required_keys(self) -> list[str]:
        return [VIEW_KEYS[v] for v in self.cfg.views] + [STATE, "task"]

    def _task(self, obs: Mapping[str, Any]) -> torch.Tensor:
        task = obs.get("task", self.tasks[0] if len(self.tasks) == 1 else None)
        if not isinstance(task, str):
            raise ObservationError(f"observation needs a task (one of: {', '.join(map(repr, self.tasks))})")
        if task in self.tasks:
            return torch.tensor([self.tasks.index(task)], device=self.device)
        if self.run.config.get("text_encoder") != "minilm":
            raise ObservationError(f"task {task!r} was not trained on and this run's task embedding is learned "
                                   f"(known: {', '.join(map(repr, self.tasks))})")
        if task not in self._text:
            from tactool.model.text import minilm_embeddings

            self._text[task] = minilm_embeddings([task]).to(self.device)
        return self._text[task]

    # -- prediction ----------------------------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, observation: Mapping[str, Any], seed: int | None = None) -> Prediction:
        """One control step. `observation`: the image features of the training dataset (uint8 RGB frames),
        observation.state and task. Frames are used in call order for the online gate."""
        frames = {v: self._frame(observation, VIEW_KEYS[v]) for v in self.cfg.views}
        state = np.asarray(observation.get(STATE), dtype=np.float32).reshape(-1) \
            if observation.get(STATE) is not None else None
        if state is None or state.shape != (self._state_dim,) or not np.isfinite(state).all():
            raise ObservationError(f"observation {STATE} must be {self._state_dim} finite values, got "
                                   f"{None if state is None else state.shape}")
        task = self._task(observation)
        rho, g = 0.0, 0.0  # a visual-wam run needs no tactile frames; given, the gate is still reported
        views = sorted(k for k in observation if is_tactile_key(k) and observation[k] is not None)
        if views:  # every tactile view given (rho is their max), as at ingest
            _, rho, g = self._gate.step_views({k: self._frame(observation, k) for k in views})
        lat = np.stack([self.encoder.encode(frames[v][None])[0] for v in self.cfg.views])  # (V, C, h, w)
        norm = self.run.norm
        ctx = Context(torch.from_numpy(norm.latents(lat))[None].to(self.device),
                      torch.from_numpy(norm.state(state))[None].to(self.device), task,
                      torch.tensor([g], dtype=torch.float32, device=self.device))
        opts = self.options if seed is None else SampleOptions(**{**self.options.__dict__, "seed": seed})
        y = sample(self.model, ctx, opts, self.cache)
        action = norm.unaction(y.action[0].cpu().numpy())
        fut_state = norm.unstate(y.state[0].cpu().numpy())
        img = y.image[0].cpu().numpy()
        tac = y.tactile[0].cpu().numpy() if y.tactile is not None else None
        pred = Prediction(action, img, tac, fut_state, float(g), float(rho))
        if getattr(self.encoder, "can_decode", False):
            pred.future_image_rgb = self.encoder.decode(norm.unlatents(img, slice(0, 2)))
            if tac is not None:
                pred.future_tactile_rgb = self.encoder.decode(norm.unlatents(tac, slice(2, 4)))
        return pred
