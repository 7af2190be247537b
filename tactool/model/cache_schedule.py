"""Choosing the diffusion-step cache schedule of a trained run: the fewest full denoiser calls whose open-loop
action MSE on calibration episodes stays within a tolerance of the uncached sampler.

Calibrate on episodes the model did not train on: on its training episodes the cache's error is understated
(docs/MODEL.md: a `small` saw +0.5% there and +9.3% on test episodes). Call 1 is always full; the others
are searched in order of size, each as a reused (`fixed:`) and an extrapolated (`taylor:`) residual.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from torch.utils.data import default_collate

from tactool.dataset.meta import split_episodes
from tactool.dataset.reader import info
from tactool.errors import DatasetError
from tactool.model import checkpoint as ck
from tactool.model.data import WamDataset
from tactool.model.evaluate import action_errors, load_eval_data, make_cache, predict_batch
from tactool.model.sample import SampleOptions
from tactool.model.train import resolve_device


@dataclass
class Calibration:
    chosen: str  # the cache spec (make_cache) to use with this run
    met: bool  # the chosen schedule is within the tolerance (else: the smallest error of all tried)
    tolerance: float
    base_mse: float  # action MSE of the uncached sampler on the calibration contexts
    episodes: list[int]
    contexts: int
    tried: list[tuple[str, float]] = field(default_factory=list)  # (spec, relative MSE change), in search order

    def best_per_size(self) -> list[tuple[str, float]]:
        best: dict[int, tuple[str, float]] = {}
        for spec, change in self.tried:
            k = spec.count("/") + 1
            if k not in best or change < best[k][1]:
                best[k] = (spec, change)
        return [best[k] for k in sorted(best)]


def calibration_episodes(root: Path, episodes: Sequence[int] | None) -> list[int]:
    """The episodes asked, else the dataset's `calib` split; never a silent fallback to training episodes."""
    if episodes is not None:
        return list(episodes)
    eps = split_episodes(root, "calib") if "calib" in (info(root).get("splits") or {}) else None
    if not eps:
        raise DatasetError(f"{root}: no `calib` split in meta/info.json; give --episodes (episodes the run did not "
                           "train on and that you will not evaluate on, for instance part of its validation split)")
    return eps


def calibrate(run_path: Path | str, dataset: Path | str, episodes: Sequence[int] | None = None, *,
              tolerance: float = 0.05, max_full: int = 3, every: int = 6, contexts: int = 96,
              sample: SampleOptions = SampleOptions(), device: str = "auto",
              progress: Callable[[int, int], None] | None = None) -> Calibration:
    if tolerance < 0 or max_full < 2 or every < 1 or contexts < 1:
        raise ValueError(f"tolerance must be >= 0 (got {tolerance}), max_full >= 2 (got {max_full}), every and "
                         f"contexts >= 1 (got {every}, {contexts})")
    run, root = ck.open_run(run_path), Path(dataset)
    dev = resolve_device(device)
    eps = calibration_episodes(root, episodes)
    data = load_eval_data(run, root, eps, dev)
    model = ck.load_model(run, dev)
    ds = WamDataset(data, run.model_config.horizon)
    picks = list(range(0, len(ds), every))[:contexts]  # every `every`-th context, one batch
    batch = default_collate([ds[i] for i in picks])
    true, mask = data.norm.unaction(batch["action"].numpy()), batch["action_mask"].numpy()
    calls = sample.calls
    sizes = range(2, min(max_full, calls) + 1)
    total = 1 + sum(2 * math.comb(calls - 1, k - 1) for k in sizes)
    done = 0

    def mse(spec: str) -> float:
        nonlocal done
        y = predict_batch(model, batch, sample, make_cache(spec), sample.seed, dev)
        done += 1
        if progress is not None:
            progress(done, total)
        return float(action_errors(data.norm.unaction(y.action.cpu().numpy()), true, mask,
                                   data.action_names)["action_mse"])

    base = mse("none")
    out = Calibration("none", True, tolerance, base, [e.index for e in data.episodes], len(picks))
    if not np.isfinite(base) or base <= 0:
        raise DatasetError(f"{root}: the uncached action MSE on episodes {out.episodes} is {base}; nothing to "
                           "calibrate against")
    for k in sizes:
        for rest in itertools.combinations(range(2, calls + 1), k - 1):
            for kind in ("fixed", "taylor"):
                spec = f"{kind}:" + "/".join(map(str, (1, *rest)))
                out.tried.append((spec, mse(spec) / base - 1))
        ok = [t for t in out.tried if t[0].count("/") == k - 1 and t[1] <= tolerance]
        if ok:
            out.chosen = min(ok, key=lambda t: t[1])[0]
            return out
    if out.tried:
        out.chosen, out.met = min(out.tried, key=lambda t: t[1])[0], False
    return out

