"""The diffusion-step cache: latency of a 10-step sample with and without it, and the open-loop action
error of both, in one run.

A model is trained first (or `--run` gives one): `tiny` on synthetic play-mahjong with the tactile cue,
6 training episodes, 2 calibration episodes and 2 test episodes, none shared. Every sampler then draws the
same noise for the same test contexts; latency is the median of single-chunk samples (batch 1), as a robot
would call it. Measured: the paper's fixed schedule (full forward at calls 1 and 3, the blocks' residual
reused at the others), the adaptive mode, and a schedule calibrated on the CALIBRATION episodes (the
dataset's `calib` split; `train` where a given dataset has none): the fewest full calls (2 or 3, call 1
always full; the residual reused or extrapolated to first order) whose action MSE there stays within +5%
of the uncached sampler. The model never trained on the calibration episodes, whose cache error is that of
unseen data (on the training episodes it is lower: small, 300 steps, +0.5% there, +9.3% on test episodes);
the test episodes never take part in the choice.
The latency of larger sizes (small, base) is measured too, on randomly initialised weights (the cost of a
forward pass does not depend on them).
Target: >= 3x faster with the open-loop action MSE within +5% of the uncached sampler (the paper: 1.8x,
1109 -> 619 ms on its GPU).

usage: python benchmarks/cache.py [--size tiny] [--train-steps 600] [--run RUN --dataset DS] [--sizes small]
       [--device cpu] [--seed 0] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="tiny", help="the trained model's size")
    ap.add_argument("--train-steps", type=int, default=600)
    ap.add_argument("--sizes", default="small", help="sizes timed with random weights (base: minutes per chunk on CPU)")
    ap.add_argument("--run", type=Path, default=None, help="an existing run (with --dataset) instead of training")
    ap.add_argument("--dataset", type=Path, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=0, help="draws another synthetic dataset and training run")
    ap.add_argument("--latency-samples", type=int, default=10)
    ap.add_argument("--keep", type=Path, default=None, help="move the dataset and the trained run here (for --run)")
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    from tactool.dataset.meta import split_episodes
    from tactool.dataset.reader import info
    from tactool.model.cache_schedule import calibrate
    from tactool.model.evaluate import ADAPTIVE_THRESHOLD, EvalOptions, evaluate

    tmp = Path(tempfile.mkdtemp(prefix="tactool-bench-cache-"))
    os.environ.setdefault("TACTOOL_CACHE", str(tmp / "cache"))
    try:
        run, ds = args.run, args.dataset
        if run is None:
            from tactool.convert import ConvertOptions, convert
            from tactool.dataset.edit import set_splits
            from tactool.model.config import make_config
            from tactool.model.train import EncoderSpec, TrainOptions, train
            from tactool.synth import SynthConfig, write_logs

            logs = write_logs(tmp / "logs", SynthConfig(episodes=10, seconds=6.0, task="play-mahjong", scale=0.25,
                                                        cue=True, seed=11 + args.seed))
            ds = convert(logs, tmp / "ds", ConvertOptions()).out
            assert ds is not None
            set_splits(ds, {"train": "0:6", "calib": "6:8", "val": "8:10"})
            t0 = time.perf_counter()
            tr = train(ds, tmp / "run", make_config("vt-wam-bias", args.size, text_encoder="learned"),
                       EncoderSpec("pixels", side=16), TrainOptions(steps=args.train_steps, batch=16, lr=1e-3,
                                                                    device=args.device, save_every=args.train_steps,
                                                                    seed=args.seed))
            run = tmp / "run"
            print(f"trained vt-wam-bias-{args.size} ({tr.parameters:,} parameters) for {args.train_steps} steps in "
                  f"{time.perf_counter() - t0:.0f} s, final loss {tr.losses['total']:.3f}")
        assert ds is not None
        t0 = time.perf_counter()
        split = "calib" if "calib" in (info(ds).get("splits") or {}) else "train"
        cal = calibrate(run, ds, split_episodes(ds, split), device=args.device)
        chosen = cal.chosen
        print(f"calibrated on the {split} episodes in {time.perf_counter() - t0:.0f} s: {chosen} "
              f"({len(cal.tried)} schedules tried; best of each size: " + ", ".join(
                  f"{spec} {err:+.1%}" for spec, err in cal.best_per_size()) + ")")
        res = evaluate(run, ds, None, EvalOptions(every=3, latency_samples=args.latency_samples, device=args.device,
                                                  caches=("none", "paper", "adaptive", chosen)))
        none = res["results"]["none"]
        print(f"{res['samples']} held-out chunks of episodes {res['episodes']}, euler 10 steps, "
              f"{torch.get_num_threads()} torch threads, {res['device']}")
        print("  cache            ms/chunk  block runs  action MSE  step-1 MSE  speed-up  MSE change")
        for name, r in res["results"].items():
            runs = f"{r['block_runs_per_chunk']:4d} of {r['denoiser_calls_per_chunk']:<3d}"
            print(f"  {name:15s} {r['latency_ms']:9.1f}  {runs}  {r['action_mse']:10.4g}  {r['action_mse_step1']:10.4g}"
                  f"  {none['latency_ms'] / r['latency_ms']:7.2f}x  {r['action_mse'] / none['action_mse'] - 1:+10.1%}")
        for name in ("paper", chosen):
            r = res["results"][name]
            speed = none["latency_ms"] / r["latency_ms"]
            change = r["action_mse"] / none["action_mse"] - 1
            print(f"{name}: speed-up {speed:.2f}x (target >= 3x), action MSE {change:+.1%} (target <= +5%): "
                  f"{'met' if speed >= 3 and change <= 0.05 else 'not met'}")
        print(f"(adaptive: threshold {ADAPTIVE_THRESHOLD})")
        for size in [s for s in args.sizes.split(",") if s]:
            _random_weights_latency(run, size, args.device, args.latency_samples, ("paper", chosen))
    finally:
        if args.keep is not None:
            shutil.move(tmp, args.keep)
            print(f"kept in {args.keep}: --run {args.keep / 'run'} --dataset {args.keep / 'ds'}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def _random_weights_latency(run: Path, size: str, device: str, n: int, caches: tuple[str, ...]) -> None:
    """ms per chunk of a model of `size` with the trained run's data shapes and random weights."""
    import statistics

    import torch

    from tactool.model import checkpoint as ck
    from tactool.model.config import make_config
    from tactool.model.evaluate import make_cache
    from tactool.model.sample import SampleOptions, noise_like, sample

    trained = ck.open_run(run).model_config
    cfg = make_config(trained.variant, size, text_encoder="learned").with_data(
        trained.latent_shape, trained.state_dim, trained.action_dim, make_config(trained.variant, size).dim,
        trained.n_tasks)
    torch.manual_seed(0)
    model = ck.build_model(cfg, None).to(device).eval()
    c, h, w = cfg.latent_shape
    from tactool.model.dit import Context

    ctx = Context(torch.randn(1, len(cfg.views), c, h, w, device=device), torch.randn(1, cfg.state_dim, device=device),
                  torch.zeros(1, dtype=torch.long, device=device), torch.full((1,), 0.6, device=device))
    times: dict[str, float] = {}
    for name in ("none", *caches):
        ms = []
        for i in range(n + 1):
            noise = noise_like(model, 1, torch.Generator().manual_seed(i), device)
            t0 = time.perf_counter()
            sample(model, ctx, SampleOptions(), make_cache(name), noise)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if i:
                ms.append((time.perf_counter() - t0) * 1000)
        times[name] = statistics.median(ms)
    print(f"{cfg.name} ({sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters, {model.net.n_tokens} "
          f"tokens, random weights): none {times['none']:.0f} ms per chunk; " + ", ".join(
              f"{c} {times[c]:.0f} ms ({times['none'] / times[c]:.2f}x)" for c in caches))


if __name__ == "__main__":
    main()
