"""The diffusion-step cache: latency of a 10-step sample with and without it, and the open-loop action
error of both, in one run.

A model is trained first (or `--run` gives one): `tiny` on synthetic play-mahjong with the tactile cue,
6 training and 2 held-out episodes. Both samplers then draw the same noise for the same held-out
contexts; latency is the median of single-chunk samples (batch 1), as a robot would call it. The cache is
the paper's fixed schedule (full forward at calls 1 and 3, the blocks' residual reused at the others);
the adaptive mode is measured beside it.
The latency of the larger sizes (small, base) is measured too, on randomly initialised weights (the cost
of a forward pass does not depend on them; training them here would take hours).
Target: >= 3x faster with the open-loop action MSE within +5% of the uncached sampler (the paper: 1.8x,
1109 -> 619 ms on its GPU).

usage: python benchmarks/cache.py [--train-steps 600] [--run RUN --dataset DS] [--sizes small] [--device cpu]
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
    ap.add_argument("--latency-samples", type=int, default=10)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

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

            logs = write_logs(tmp / "logs", SynthConfig(episodes=8, seconds=6.0, task="play-mahjong", scale=0.25,
                                                        cue=True, seed=11))
            ds = convert(logs, tmp / "ds", ConvertOptions()).out
            assert ds is not None
            set_splits(ds, {"train": "0:6", "val": "6:8"})
            t0 = time.perf_counter()
            tr = train(ds, tmp / "run", make_config("vt-wam-bias", args.size, text_encoder="learned"),
                       EncoderSpec("pixels", side=16), TrainOptions(steps=args.train_steps, batch=16, lr=1e-3,
                                                                    device=args.device, save_every=args.train_steps))
            run = tmp / "run"
            print(f"trained vt-wam-bias-{args.size} ({tr.parameters:,} parameters) for {args.train_steps} steps in "
                  f"{time.perf_counter() - t0:.0f} s, final loss {tr.losses['total']:.3f}")
        assert ds is not None
        res = evaluate(run, ds, None, EvalOptions(every=3, latency_samples=args.latency_samples, device=args.device,
                                                  caches=("none", "paper", "adaptive")))
        none, paper = res["results"]["none"], res["results"]["paper"]
        print(f"{res['samples']} held-out chunks of episodes {res['episodes']}, euler 10 steps, "
              f"{torch.get_num_threads()} torch threads, {res['device']}")
        print("  cache   ms/chunk  block runs  action MSE  step-1 MSE")
        for name, r in res["results"].items():
            runs = f"{r['block_runs_per_chunk']:4d} of {r['denoiser_calls_per_chunk']:<3d}"
            print(f"  {name:6s} {r['latency_ms']:9.1f}  {runs}"
                  f"  {r['action_mse']:10.4g}  {r['action_mse_step1']:10.4g}")
        speed = none["latency_ms"] / paper["latency_ms"]
        change = paper["action_mse"] / none["action_mse"] - 1
        print(f"speed-up {speed:.2f}x (target >= 3x), action MSE {change:+.1%} (target <= +5%): "
              f"{'met' if speed >= 3 and change <= 0.05 else 'not met'}")
        ada = res["results"]["adaptive"]
        print(f"adaptive (threshold {ADAPTIVE_THRESHOLD}): {none['latency_ms'] / ada['latency_ms']:.2f}x, action MSE "
              f"{ada['action_mse'] / none['action_mse'] - 1:+.1%}")
        for size in [s for s in args.sizes.split(",") if s]:
            _random_weights_latency(run, size, args.device, args.latency_samples)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _random_weights_latency(run: Path, size: str, device: str, n: int) -> None:
    """ms per chunk of a model of `size` with the trained run's data shapes and random weights."""
    import statistics

    import torch

    from tactool.model import checkpoint as ck
    from tactool.model.config import make_config
    from tactool.model.sample import SampleOptions, StepCache, noise_like, sample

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
    for name, make in (("none", StepCache), ("paper", StepCache.paper)):
        ms = []
        for i in range(n + 1):
            noise = noise_like(model, 1, torch.Generator().manual_seed(i), device)
            t0 = time.perf_counter()
            sample(model, ctx, SampleOptions(), make(), noise)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if i:
                ms.append((time.perf_counter() - t0) * 1000)
        times[name] = statistics.median(ms)
    print(f"{cfg.name} ({sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters, {model.net.n_tokens} "
          f"tokens, random weights): {times['none']:.0f} ms -> {times['paper']:.0f} ms per chunk, "
          f"{times['none'] / times['paper']:.2f}x")


if __name__ == "__main__":
    main()
