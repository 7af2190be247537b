"""Open-loop evaluation of a run on a dataset: sample the action chunk and the future latents at frames
of held-out episodes and compare them with what was recorded, with and without the diffusion-step cache.

Reported per cache mode: action MSE in the dataset's units (overall, per named dimension, at chunk step 1
and averaged over the chunk, padding past the episode end excluded), future-latent MSE (normalised, per
modality) and the latency of one chunk (batch 1). Contexts come from the latent cache, like training.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import default_collate

from tactool.dataset.meta import split_episodes
from tactool.errors import DatasetError
from tactool.model import checkpoint as ck
from tactool.model.data import WamData, WamDataset, check_schema, load_data, rotation_start
from tactool.model.diffusion import EDMDenoiser
from tactool.model.dit import Targets
from tactool.model.sample import SampleOptions, StepCache, noise_like, sample
from tactool.model.train import EncoderSpec, resolve_device, to_model

F32 = npt.NDArray[np.float32]
ADAPTIVE_THRESHOLD = 0.3  # accumulated relative L1 change of the modulated input before a full call
CACHES: dict[str, Callable[[], StepCache]] = {"none": StepCache, "paper": StepCache.paper,
                                             "adaptive": lambda: StepCache("adaptive", threshold=ADAPTIVE_THRESHOLD)}
CACHE_SPECS = ("none", "paper", "adaptive[:THRESHOLD]", "fixed:CALLS", "taylor:CALLS")


def make_cache(spec: str) -> StepCache:
    """A cache from its name: none, paper, adaptive (threshold 0.3) or adaptive:0.2, fixed:1/6/7 (full at
    those 1-based denoiser calls, the residual reused), taylor:1/6/7 (the same, residual extrapolated to
    first order)."""
    name, _, arg = spec.partition(":")
    try:
        if name in CACHES and not arg:
            return CACHES[name]()
        if name == "adaptive":
            return StepCache("adaptive", threshold=float(arg))
        if name in ("fixed", "taylor") and arg:
            calls = tuple(int(c) for c in arg.split("/"))
            if min(calls) < 1:
                raise ValueError("calls are 1-based")
            return StepCache("fixed", calls, order=int(name == "taylor"))
    except ValueError as err:
        raise ValueError(f"bad cache {spec!r}: {err}") from err
    raise ValueError(f"unknown cache {spec!r}; expected {', '.join(CACHE_SPECS)}")


@dataclass(frozen=True)
class EvalOptions:
    every: int = 5  # frames between evaluated contexts
    batch: int = 32
    latency_samples: int = 5
    caches: tuple[str, ...] = ("none", "paper")
    sample: SampleOptions = SampleOptions()
    device: str = "auto"

    def __post_init__(self) -> None:
        for c in self.caches:
            make_cache(c)
        if self.every < 1:
            raise ValueError(f"every must be >= 1, got {self.every}")


def eval_episodes(root: Path, episodes: Sequence[int] | None) -> tuple[list[int] | None, str]:
    """The episodes asked; else the validation split; else all."""
    from tactool.dataset.reader import info

    if episodes is not None:
        return list(episodes), "given"
    splits = info(root).get("splits") or {}
    for name in ("val", "validation", "test"):
        if name in splits:
            return split_episodes(root, name), name
    return None, "all"


def load_eval_data(run: ck.Run, root: Path, episodes: Sequence[int] | None, device: str = "cpu") -> WamData:
    enc = run.config["encoder"]
    encoder = EncoderSpec.from_config(enc).make(device if device.startswith("cuda") else "cpu")
    data = load_data(root, encoder, run.model_config, episodes=episodes, norm=run.norm)
    check_schema(run.schema, data.schema, root, str(run.path))
    if data.encoder_key != enc.get("key"):
        raise DatasetError(f"{root}: latents from encoder {data.encoder_key}, the run was trained on {enc.get('key')}")
    return data


def predict_batch(model: EDMDenoiser, batch: dict[str, torch.Tensor], opts: SampleOptions, cache: StepCache,
                  seed: int, device: str) -> Targets:
    """Samples for a collated batch, each from unit noise drawn with `seed` (the same for every cache mode)."""
    _, ctx, _ = to_model(batch, device)
    noise = noise_like(model, ctx.state.shape[0], torch.Generator().manual_seed(seed), device)
    return sample(model, ctx, opts, cache, noise)


def evaluate(run_path: Path | str, dataset: Path | str, episodes: Sequence[int] | None = None,
             opts: EvalOptions = EvalOptions(), progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    run = ck.open_run(run_path)
    root = Path(dataset)
    device = resolve_device(opts.device)
    eps, source = eval_episodes(root, episodes)
    data = load_eval_data(run, root, eps, device)
    model = ck.load_model(run, device)
    ds = WamDataset(data, run.model_config.horizon)
    picks = [i for i, (_, t) in enumerate(ds.index) if t % opts.every == 0]
    names = data.action_names
    phases = _phases(root, ds, picks)
    total = len(opts.caches) * len(picks)
    out: dict[str, Any] = {"run": str(run.path), "dataset": str(root), "episodes": [e.index for e in data.episodes],
                           "episode_source": source, "samples": len(picks), "every": opts.every,
                           "sampler": opts.sample.sampler, "steps": opts.sample.steps, "device": device,
                           "action_names": names, "results": {}}
    done = 0
    for mode in opts.caches:
        cache = make_cache(mode)
        preds: list[F32] = []
        fut_err: dict[str, list[float]] = {"image": [], "tactile": [], "state": []}
        for b0 in range(0, len(picks), opts.batch):
            idx = picks[b0:b0 + opts.batch]
            batch = default_collate([ds[i] for i in idx])
            y = predict_batch(model, batch, opts.sample, cache, opts.sample.seed + b0, device)
            preds.append(y.action.cpu().numpy())
            fut_err["image"].extend(((y.image.cpu() - batch["future_image"]) ** 2).flatten(1).mean(1).tolist())
            if y.tactile is not None:
                fut_err["tactile"].extend(((y.tactile.cpu() - batch["future_tactile"]) ** 2).flatten(1).mean(1)
                                          .tolist())
            fut_err["state"].extend(((y.state.cpu() - batch["future_state"]) ** 2).mean(1).tolist())
            done += len(idx)
            if progress is not None:
                progress(done, total)
        pred = data.norm.unaction(np.concatenate(preds))  # (n, H, A)
        true = data.norm.unaction(np.stack([ds[i]["action"].numpy() for i in picks]))
        mask = np.stack([ds[i]["action_mask"].numpy() for i in picks])
        res = action_errors(pred, true, mask, names)
        res["action_mse_by_phase"] = _by_phase(pred, true, mask, phases)
        res["future_latent_mse"] = {k: float(np.mean(v)) for k, v in fut_err.items() if v}
        res["latency_ms"] = _latency(model, ds, picks[: opts.latency_samples], opts.sample, make_cache(mode), device)
        res["block_runs_per_chunk"] = cache.block_runs
        res["denoiser_calls_per_chunk"] = cache.calls
        out["results"][mode] = res
    return out


def action_errors(pred: F32, true: F32, mask: npt.NDArray[np.floating[Any]], names: Sequence[str]) -> dict[str, Any]:
    """MSE of (n, H, A) chunks in the dataset's units, padding (mask 0) excluded. The rotation dimensions
    (ee_rx, ee_ry, ee_rz) are the components of the rotation error R_true^-1 R_pred as a rotation vector, so a
    prediction equal as a rotation but written with the other sign near pi counts as exact."""
    err = (pred.astype(np.float64) - true.astype(np.float64)) ** 2
    if (at := rotation_start(names)) is not None:
        from scipy.spatial.transform import Rotation

        rp, rt = (Rotation.from_rotvec(a[..., at:at + 3].reshape(-1, 3).astype(np.float64)) for a in (pred, true))
        err[..., at:at + 3] = ((rt.inv() * rp).as_rotvec() ** 2).reshape(err[..., at:at + 3].shape)
    w = mask[..., None].astype(np.float64)
    per_dim = (err * w).sum(axis=(0, 1)) / max(1.0, float(w.sum()))
    return {"action_mse": float(per_dim.mean()),
            "action_mse_step1": float(err[:, 0].mean()),
            "action_mse_by_step": [float((err[:, h] * w[:, h]).sum() / max(1.0, float(w[:, h].sum() * err.shape[2])))
                                   for h in range(err.shape[1])],
            "action_mse_per_dim": {n: float(v) for n, v in zip(names, per_dim, strict=True)}}


def _phases(root: Path, ds: WamDataset, picks: Sequence[int]) -> npt.NDArray[np.int8] | None:
    """The contact phase (approach / contact / release, from the gate) of each evaluated frame."""
    from tactool.dataset import phasefile as phases_io

    try:
        ph, _, _ = phases_io.load(root)
    except DatasetError:
        return None  # no gate: no phases
    at = {(int(e), int(f)): int(p) for e, f, p in zip(ph["episode_index"], ph["frame_index"], ph["phase"],
                                                      strict=True)}
    eps = [ep.index for ep in ds.data.episodes]
    return np.asarray([at.get((eps[ds.index[i][0]], ds.index[i][1]), -1) for i in picks], np.int8)


def _by_phase(pred: F32, true: F32, mask: npt.NDArray[np.floating[Any]],
              phases: npt.NDArray[np.int8] | None) -> dict[str, float]:
    from tactool.core.phases import PHASE_NAMES

    if phases is None:
        return {}
    out: dict[str, float] = {}
    for code, name in enumerate(PHASE_NAMES):
        sel = phases == code
        if sel.any():
            err = (pred[sel].astype(np.float64) - true[sel].astype(np.float64)) ** 2
            w = mask[sel][..., None].astype(np.float64)
            out[name] = float((err * w).sum() / max(1.0, float(w.sum() * err.shape[2])))
    return out


def _latency(model: EDMDenoiser, ds: WamDataset, idx: Sequence[int], opts: SampleOptions, cache: StepCache,
             device: str) -> float:
    """Median ms of one chunk (batch 1), after one warm-up."""
    if not idx:
        return float("nan")
    times: list[float] = []
    for n, i in enumerate([idx[0], *idx]):
        batch = default_collate([ds[i]])
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        predict_batch(model, batch, opts, cache, opts.seed, device)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if n:
            times.append((time.perf_counter() - t0) * 1000)
    return float(np.median(times))
