"""Training samples/s: tactool's world-model samples from the latent cache against lerobot's
LeRobotDataset.__getitem__, which decodes the four videos for every sample. In one run, same dataset.

The dataset: synthetic episodes at the standard resolution (two 640x480 cameras, two 400x700 tactile views,
AV1). Both sides draw the same shuffled frame indices, single process (num_workers 0), batches of 16:
  - lerobot: frames at t of the four videos plus the action chunk a_t..a_{t+19} through delta_timestamps
    (the future frames a world model also needs are not even asked for, which only flatters lerobot);
  - tactool: WamDataset samples (context latents of the four views, the action chunk, latents and state at
    t+20, gate), collated, after load_data has read the latents from a warm cache (its time is printed too).
Target: >= 10x.

usage: python benchmarks/dataloader.py [--episodes 2] [--seconds 6] [--samples 96]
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
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--samples", type=int, default=96, help="samples timed on the lerobot side")
    ap.add_argument("--batch", type=int, default=16)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from torch.utils.data import default_collate

    from tactool.convert import ConvertOptions, convert
    from tactool.model.config import make_config
    from tactool.model.data import VIEW_KEYS, WamDataset, load_data
    from tactool.model.train import EncoderSpec
    from tactool.synth import SynthConfig, write_logs

    tmp = Path(tempfile.mkdtemp(prefix="tactool-bench-loader-"))
    os.environ["TACTOOL_CACHE"] = str(tmp / "cache")
    try:
        logs = write_logs(tmp / "logs", SynthConfig(format="mcap", episodes=args.episodes, seconds=args.seconds,
                                                   seed=3, task="mixed"))
        root = convert(logs, tmp / "ds", ConvertOptions()).out
        assert root is not None
        cfg = make_config("vt-wam-bias", "tiny", text_encoder="learned")
        enc = EncoderSpec("pixels", side=16).make()
        t0 = time.perf_counter()
        load_data(root, enc, cfg)  # fills the cache: video decode + encode, once per dataset
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        data = load_data(root, enc, cfg)
        warm = time.perf_counter() - t0
        ds = WamDataset(data, cfg.horizon)
        g = torch.Generator().manual_seed(0)
        order = torch.randperm(len(ds), generator=g).tolist()
        n = len(order)
        print(f"{args.episodes} episodes of {args.seconds:g} s at 640x480 / 400x700 ({n} frames), "
              f"{torch.get_num_threads()} torch threads")
        print(f"tactool load_data: {first:.1f} s first (decode + encode into the cache), {warm:.2f} s from the cache")

        fps = 30
        lr = LeRobotDataset("local/bench", root=root, delta_timestamps={"action": [k / fps for k in range(20)]})
        keys = list(VIEW_KEYS.values())
        lr[order[0]]  # warm-up: decoder set-up
        m = min(args.samples, n)
        t0 = time.perf_counter()
        for s in range(0, m, args.batch):
            batch = default_collate([lr[i] for i in order[s:s + args.batch]])
            assert all(batch[k].shape[0] == len(order[s:s + args.batch]) for k in keys)
        lr_rate = m / (time.perf_counter() - t0)

        reps = max(1, 2000 // n)
        t0 = time.perf_counter()
        for _ in range(reps):
            for s in range(0, n, args.batch):
                batch = default_collate([ds[i] for i in order[s:s + args.batch]])
        ours = reps * n / (time.perf_counter() - t0)
        print(f"lerobot LeRobotDataset.__getitem__ (4 videos decoded): {lr_rate:9.1f} samples/s ({m} samples)")
        print(f"tactool WamDataset from the latent cache:             {ours:9.1f} samples/s ({reps * n} samples)")
        print(f"ratio: {ours / lr_rate:.0f}x (target >= 10x)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
