"""The paper's ablation (Table ablation_sr) on a task where touch decides the motion.

Synthetic play-mahjong with the hidden cue (tactool.synth SynthConfig.cue): the tile's ridge presses the
gel near its top or its bottom, the cameras see the same tile either way, and in sustained contact the tile
goes to that side. visual-wam, vt-wam and vt-wam-bias (tiny, same seed, same data) are trained on the
training episodes and evaluated open loop on held-out ones. Success rates need a robot; the open-loop
action error, overall and in the contact phase where the cue decides the motion, is what is measured here.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tactool.files import write_text
from tactool.model.config import VARIANTS, make_config

MOVE_M = 0.01  # a chunk whose recorded end-effector y travels more than this is a decision to score


@dataclass(frozen=True)
class AblationOptions:
    train_episodes: int = 24
    val_episodes: int = 8
    seconds: float = 6.0
    scale: float = 0.25
    steps: int = 1500
    batch: int = 16
    lr: float = 1e-3  # from scratch, not the paper's fine-tuning rate
    seeds: tuple[int, ...] = (0, 1, 2)
    data_seed: int = 0
    every: int = 2  # evaluated frames
    variants: tuple[str, ...] = tuple(VARIANTS)


def run_ablation(out: Path | str, opts: AblationOptions = AblationOptions(),
                 log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    from tactool.convert import ConvertOptions, convert
    from tactool.dataset.edit import set_splits
    from tactool.model.evaluate import EvalOptions, evaluate
    from tactool.model.sample import SampleOptions
    from tactool.model.train import EncoderSpec, TrainOptions, train
    from tactool.synth import SynthConfig, write_logs

    out = Path(out)
    n = opts.train_episodes + opts.val_episodes
    ds = out / "dataset"
    if not (ds / "meta" / "info.json").is_file():
        log(f"synthetic play-mahjong with the tactile cue: {n} episodes of {opts.seconds:g} s")
        logs = write_logs(out / "logs", SynthConfig(format="mcap", episodes=n, seconds=opts.seconds,
                                                    task="play-mahjong", seed=opts.data_seed, scale=opts.scale,
                                                    cue=True))
        res = convert(logs, ds, ConvertOptions())
        if res.out is None or res.rejected:
            raise RuntimeError(f"{ds}: the synthetic logs did not all convert: {res.rejected}")
        set_splits(ds, {"train": f"0:{opts.train_episodes}", "val": f"{opts.train_episodes}:{n}"})
    enc = EncoderSpec("pixels", side=16)
    per_seed: list[dict[str, Any]] = []
    for seed in opts.seeds:
        for variant in opts.variants:
            cfg = make_config(variant, "tiny", text_encoder="learned")
            run = out / "runs" / f"{variant}-s{seed}"
            topts = TrainOptions(steps=opts.steps, batch=opts.batch, lr=opts.lr, seed=seed, save_every=opts.steps)
            if _finished(run, topts):
                log(f"{cfg.name} seed {seed}: trained already")
                params, loss, seconds = _trained(run, topts)
            else:
                log(f"train {cfg.name} seed {seed}: {opts.steps} steps")
                tr = train(ds, run, cfg, enc, topts, overwrite=True)
                params, loss, seconds = tr.parameters, tr.losses.get("total"), tr.seconds
            log(f"evaluate {cfg.name} seed {seed} on the held-out episodes")
            ev = evaluate(run, ds, None, EvalOptions(every=opts.every, caches=("none",),
                                                     sample=SampleOptions(seed=seed)))
            r = ev["results"]["none"]
            per_seed.append({"variant": variant, "seed": seed, "tactile": cfg.tactile, "bias": cfg.bias,
                             "parameters": params, "train_seconds": round(seconds, 1), "final_loss": loss,
                             "direction_accuracy": direction_accuracy(run, ds, opts.every, seed),
                             "action_mse": r["action_mse"],
                             "position_mse": sum(r["action_mse_per_dim"][k] for k in ("ee_x", "ee_y", "ee_z")) / 3,
                             "ee_y_mse": r["action_mse_per_dim"]["ee_y"],
                             "gripper_mse": r["action_mse_per_dim"]["gripper_close"],
                             "contact_mse": r["action_mse_by_phase"].get("contact"),
                             "future_tactile_mse": r["future_latent_mse"].get("tactile"),
                             "val_episodes": ev["episodes"], "samples": ev["samples"]})
    rows = summarise(per_seed, opts.variants)
    result = {"options": asdict(opts), "dataset": str(ds), "rows": rows, "per_seed": per_seed}
    write_text(out / "results.json", json.dumps(result, indent=2) + "\n")
    write_text(out / "table.md", table(rows) + "\n")
    return result


def _finished(run: Path, topts: Any) -> bool:
    from tactool.model import checkpoint as ck

    try:
        r = ck.open_run(run)
    except ck.RunError:
        return False
    train = r.config.get("train", {})
    return r.step == topts.steps and all(train.get(k) == getattr(topts, k) for k in ("steps", "batch", "lr", "seed"))


def _trained(run: Path, topts: Any) -> tuple[int, float | None, float]:
    """(parameters, final loss, training seconds) of a finished run, from its files."""
    import csv

    from safetensors.torch import load_file

    params = sum(int(v.numel()) for k, v in load_file(str(run / "model.safetensors")).items() if "text_table" not in k)
    with open(run / "losses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return params, None, float("nan")
    return params, float(rows[-1]["total"]), topts.steps * topts.batch / float(rows[-1]["samples_per_s"])


def direction_accuracy(run: Path, dataset: Path, every: int, seed: int) -> float:
    """Share of held-out chunks whose recorded end-effector y travels more than MOVE_M in which the
    predicted chunk travels the same way: does the robot take the tile to the side the cue says."""
    import numpy as np
    from torch.utils.data import default_collate

    from tactool.model import checkpoint as ck
    from tactool.model.data import WamDataset
    from tactool.model.evaluate import eval_episodes, load_eval_data, predict_batch
    from tactool.model.sample import SampleOptions, StepCache

    r = ck.open_run(run)
    eps, _ = eval_episodes(dataset, None)
    data = load_eval_data(r, dataset, eps)
    model = ck.load_model(r)
    ds = WamDataset(data, r.model_config.horizon)
    yi = data.action_names.index("ee_y")
    picks = list(range(0, len(ds), every))
    hits = total = 0
    for b0 in range(0, len(picks), 64):
        bt = default_collate([ds[i] for i in picks[b0:b0 + 64]])
        y = predict_batch(model, bt, SampleOptions(seed=seed), StepCache(), seed + b0, "cpu")
        pred, true = data.norm.unaction(y.action.numpy()), data.norm.unaction(bt["action"].numpy())
        last = bt["action_mask"].numpy().sum(1).astype(int) - 1
        rows = np.arange(len(last))
        dt, dp = true[rows, last, yi] - true[:, 0, yi], pred[rows, last, yi] - pred[:, 0, yi]
        sel = np.abs(dt) > MOVE_M
        hits += int((np.sign(dp[sel]) == np.sign(dt[sel])).sum())
        total += int(sel.sum())
    return hits / total if total else float("nan")


METRICS = ("direction_accuracy", "action_mse", "position_mse", "ee_y_mse", "gripper_mse", "contact_mse",
           "future_tactile_mse", "final_loss", "train_seconds")


def summarise(per_seed: list[dict[str, Any]], variants: tuple[str, ...]) -> list[dict[str, Any]]:
    """Mean and standard deviation over seeds, one row per variant."""
    import numpy as np

    rows = []
    for v in variants:
        runs = [r for r in per_seed if r["variant"] == v]
        row: dict[str, Any] = {"variant": v, "tactile": runs[0]["tactile"], "bias": runs[0]["bias"],
                               "seeds": [r["seed"] for r in runs], "parameters": runs[0]["parameters"]}
        for m in METRICS:
            vals = [float(r[m]) for r in runs if r[m] is not None]
            row[m] = float(np.mean(vals)) if vals else None
            row[f"{m}_std"] = float(np.std(vals)) if vals else None
        rows.append(row)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    names = {"visual-wam": "Visual WAM", "vt-wam": "Visuo-tactile WAM", "vt-wam-bias": "Visuo-tactile WAM + Bias"}

    def f(r: dict[str, Any], k: str, pct: bool = False) -> str:
        v, sd = r.get(k), r.get(f"{k}_std")
        if v is None or sd is None:
            return "n/a"
        return f"{100 * v:.1f} ± {100 * sd:.1f}" if pct else f"{v:.3g} ± {sd:.2g}"

    lines = ["| Method | Tactile | Attn. Bias | direction acc. (%) | position MSE (m²) | gripper MSE | "
             "action MSE (all dims) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {names.get(r['variant'], r['variant'])} | {'yes' if r['tactile'] else 'no'} | "
                     f"{'yes' if r['bias'] else 'no'} | {f(r, 'direction_accuracy', True)} | "
                     f"{f(r, 'position_mse')} | {f(r, 'gripper_mse')} | {f(r, 'action_mse')} |")
    return "\n".join(lines)
