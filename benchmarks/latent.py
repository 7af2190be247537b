"""Tactile latents on CPU, in one run:

  - frames/s of each encoder at its default input size: pixels, the tactool VAE, and the Wan 2.1 VAE and
    a Stable-Diffusion-sized AutoencoderKL at their real architectures (randomly initialised: the cost of a
    forward pass does not depend on the weights, and no weights are downloaded);
  - t-SNE seconds for 10k points (openTSNE and scikit-learn, after PCA to 50 dimensions);
  - the latent cache: frames/s of a second encode of the same dataset against the first.

usage: python benchmarks/latent.py [--frames 16] [--points 10000] [--skip-sklearn]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _rate(enc: object, frames: np.ndarray) -> float:
    enc.encode(frames[:2])  # type: ignore[attr-defined]  # warm-up: first-call allocations
    t0 = time.perf_counter()
    enc.encode(frames)  # type: ignore[attr-defined]
    return len(frames) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=16, help="frames per encoder timing")
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--skip-sklearn", action="store_true", help="scikit-learn's t-SNE is the slow one")
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch
    from diffusers import AutoencoderKL, AutoencoderKLWan

    from tactool.convert import ConvertOptions, convert
    from tactool.latent.encode import encode_dataset
    from tactool.latent.encoders import make_encoder
    from tactool.latent.tactile_vae import train_vae
    from tactool.latent.tsne import TsneOptions, embed, has_opentsne
    from tactool.synth import SynthConfig, write_logs

    tmp = Path(tempfile.mkdtemp(prefix="tactool-bench-latent-"))
    os.environ["TACTOOL_CACHE"] = str(tmp / "cache")
    try:
        torch.manual_seed(0)
        rng = np.random.default_rng(0)
        frames = rng.integers(0, 256, (args.frames, 700, 400, 3), dtype=np.uint8)  # a real tactile view's size
        AutoencoderKLWan().save_pretrained(tmp / "wan")  # type: ignore[attr-defined]  # the Wan 2.1 VAE's architecture (its defaults)
        AutoencoderKL(block_out_channels=(128, 256, 512, 512), latent_channels=4,
                      down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4,
                      layers_per_block=2).save_pretrained(tmp / "kl")  # type: ignore[attr-defined]  # Stable Diffusion's VAE
        logs = write_logs(tmp / "logs", SynthConfig(format="mcap", episodes=3, seconds=4.0, scale=0.25, seed=1))
        root = convert(logs, tmp / "ds", ConvertOptions()).out
        assert root is not None
        train_vae(root, tmp / "vae", epochs=2, seed=0)

        print(f"encoders on {args.frames} frames of 700x400, {torch.get_num_threads()} torch threads "
              f"({os.cpu_count()} cores):")
        for name, weights in (("pixels", None), ("tactool", tmp / "vae"), ("diffusers-kl", tmp / "kl"),
                              ("wan", tmp / "wan")):
            enc = make_encoder(name, weights)
            n = args.frames if name in ("pixels", "tactool") else max(2, args.frames // 4)
            print(f"  {name:13s} input {enc.size:3d}  {_rate(enc, frames[:n]):8.1f} frames/s")

        centres = rng.normal(0, 4, (8, 256))
        x = (centres[rng.integers(0, 8, args.points)] + rng.normal(0, 1, (args.points, 256))).astype(np.float32)
        backends = (["opentsne"] if has_opentsne() else []) + ([] if args.skip_sklearn else ["sklearn"])
        for b in backends:
            t0 = time.perf_counter()
            embed(x, TsneOptions(backend=b, seed=0))
            print(f"t-SNE of {args.points} points (256-d, PCA to 50), {b:8s}: {time.perf_counter() - t0:6.1f} s")

        enc = make_encoder("tactool", tmp / "vae")
        t0 = time.perf_counter()
        first = encode_dataset(root, enc)
        t1 = time.perf_counter() - t0
        t0 = time.perf_counter()
        second = encode_dataset(root, enc)
        t2 = time.perf_counter() - t0
        assert second.computed == 0
        print(f"cache: first encode {len(first) / t1:7.1f} frames/s (video decode + VAE), second "
              f"{len(second) / t2:7.1f} frames/s = {t1 / t2:.0f}x faster ({len(first)} frames)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
