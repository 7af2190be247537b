"""tactool's own small convolutional VAE of tactile frames, trained on a dataset's frames on CPU in minutes.

Architecture (VAEConfig defaults): input 3 x 64 x 64 in [-1, 1]; four blocks of a stride-2 4x4 conv,
GroupNorm and SiLU (16, 32, 64, 64 channels) down to 64 x 4 x 4; a 1x1 conv to the posterior mean and
log-variance of an 8 x 4 x 4 latent (128 values). The decoder mirrors it with 4x4 transposed convs and a
3x3 conv to RGB. Loss: per-value MSE + kl_weight x per-value KL to N(0, 1). About 3 ms a frame per
training pass on two CPU threads: 1,000 frames x 8 epochs take about 25 s (32-128 channels: 3x that).

The encoder's latent is the posterior mean, normalised per channel with the mean/std of the training
frames' latents (stored in the checkpoint, as Wan's config stores its own), so latents are unit-scale.

Checkpoint: DIR/model.safetensors (weights; safetensors only, never pickle) and DIR/config.json
(architecture, normalisation, training settings, dataset path and fingerprint, loss history).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from tactool.errors import TactoolError, one_line
from tactool.latent.base import F32, U8, files_digest, resize_frames, torch_decode, torch_encode

FORMAT = "tactool-vae"
VERSION = 1
WEIGHTS, CONFIG = "model.safetensors", "config.json"


@dataclass(frozen=True)
class VAEConfig:
    size: int = 64  # input side; a multiple of 2^len(channels)
    channels: tuple[int, ...] = (16, 32, 64, 64)  # one stride-2 block each
    latent_channels: int = 8
    groups: int = 8  # GroupNorm groups; divides every channel count

    def __post_init__(self) -> None:
        down = 2 ** len(self.channels)
        if self.size % down or self.size < down:
            raise ValueError(f"VAE size {self.size} must be a positive multiple of {down}")
        if any(c % self.groups for c in self.channels):
            raise ValueError(f"VAE channels {self.channels} must all be multiples of groups={self.groups}")
        if self.latent_channels < 1:
            raise ValueError("VAE latent_channels must be >= 1")

    @property
    def latent_shape(self) -> tuple[int, int, int]:
        side = self.size // 2 ** len(self.channels)
        return self.latent_channels, side, side


class TrainSettings(TypedDict):
    epochs: int
    batch: int
    lr: float
    kl_weight: float
    seed: int
    threads: int
    sides: list[str]
    max_frames: int | None
    frames: int


class CheckpointConfig(TypedDict):
    """config.json of a tactool VAE checkpoint."""

    format: str
    version: int
    arch: dict[str, Any]
    latents_mean: list[float]
    latents_std: list[float]
    training: TrainSettings
    dataset: dict[str, Any]
    loss_history: list[dict[str, float]]
    seconds: float


def build_model(cfg: VAEConfig) -> Any:
    """The torch module (built lazily so importing this file does not import torch)."""
    import torch
    from torch import nn

    def block(cin: int, cout: int, up: bool) -> nn.Module:
        conv = nn.ConvTranspose2d(cin, cout, 4, 2, 1) if up else nn.Conv2d(cin, cout, 4, 2, 1)
        return nn.Sequential(conv, nn.GroupNorm(cfg.groups, cout), nn.SiLU())

    class TactileVAE(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            ch = (3, *cfg.channels)
            self.encoder = nn.Sequential(*(block(ch[i], ch[i + 1], False) for i in range(len(cfg.channels))))
            self.to_moments = nn.Conv2d(ch[-1], 2 * cfg.latent_channels, 1)
            self.from_latent = nn.Sequential(nn.Conv2d(cfg.latent_channels, ch[-1], 1), nn.SiLU())
            rev = cfg.channels[::-1]  # 128, 128, 64, 32
            outs = (*rev[1:], rev[-1])  # 128, 64, 32, 32: one transposed conv per encoder block
            self.decoder = nn.Sequential(*(block(a, b, True) for a, b in zip(rev, outs, strict=True)))
            self.to_rgb = nn.Conv2d(outs[-1], 3, 3, 1, 1)

        def moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            h = self.to_moments(self.encoder(x))  # (B, 2C, h, w)
            mu, logvar = h.chunk(2, dim=1)
            return mu, logvar.clamp(-30.0, 20.0)

        def decode(self, z: torch.Tensor) -> torch.Tensor:
            return self.to_rgb(self.decoder(self.from_latent(z)))  # (B, 3, S, S)

    return TactileVAE()


def load_tactile_vae(path: Path | str, device: str = "cpu") -> tuple[Any, CheckpointConfig, str]:
    """(model in eval mode, its config, digest of the checkpoint files) from a train_vae folder."""
    from safetensors.torch import load_file

    d = Path(path).expanduser()
    if not d.is_dir():
        raise TactoolError(f"{d}: not a tactool VAE folder (expected {WEIGHTS} + {CONFIG} from "
                           "`tactool latent train-vae`)")
    for name in (CONFIG, WEIGHTS):
        if not (d / name).is_file():
            raise TactoolError(f"{d}: no {name}; a tactool VAE folder holds {WEIGHTS} + {CONFIG} "
                               "(written by `tactool latent train-vae`)")
    try:
        cfg: CheckpointConfig = json.loads((d / CONFIG).read_text())
        if cfg.get("format") != FORMAT:
            raise ValueError(f"format is {cfg.get('format')!r}, not {FORMAT!r}")
        if int(cfg.get("version", 0)) > VERSION:
            raise ValueError(f"version {cfg.get('version')} is newer than this tactool reads ({VERSION})")
        arch = VAEConfig(**{**cfg["arch"], "channels": tuple(cfg["arch"]["channels"])})
        mean, std = cfg["latents_mean"], cfg["latents_std"]
        if len(mean) != arch.latent_channels or len(std) != arch.latent_channels or min(std) <= 0:
            raise ValueError("latents_mean/latents_std do not fit latent_channels")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TactoolError(f"{d / CONFIG}: not a tactool VAE config: {one_line(str(err))}") from err
    model = build_model(arch)
    try:
        model.load_state_dict(load_file(str(d / WEIGHTS)), strict=True)
    except Exception as err:  # SafetensorError for a damaged file, RuntimeError for a mismatch
        raise TactoolError(f"{d / WEIGHTS}: weights do not load into the configured VAE: "
                           f"{one_line(str(err))}") from err
    return model.to(device).eval(), cfg, files_digest([d / WEIGHTS, d / CONFIG])


class TactileVAEEncoder:
    name = "tactool"
    can_decode = True

    def __init__(self, path: Path, size: int | None = None, device: str = "cpu", batch: int = 128) -> None:
        import torch

        self.model, self.config, digest = load_tactile_vae(path, device)
        arch = self.config["arch"]
        trained = int(arch["size"])
        if size is not None and size != trained:
            raise TactoolError(f"{path}: this VAE was trained at {trained}x{trained}; its input size cannot be "
                               f"{size} (leave --size out)")
        self.size, self.batch, self.device = trained, int(batch), device
        c = int(arch["latent_channels"])
        self.mean = torch.tensor(self.config["latents_mean"], dtype=torch.float32, device=device).view(1, c, 1, 1)
        self.std = torch.tensor(self.config["latents_std"], dtype=torch.float32, device=device).view(1, c, 1, 1)
        self.key = f"tactool-{digest}-{self.size}"
        side = trained // 2 ** len(arch["channels"])
        self.latent_shape = (c, side, side)

    def _enc(self, x: Any) -> Any:
        return (self.model.moments(x)[0] - self.mean) / self.std

    def _dec(self, z: Any) -> Any:
        return self.model.decode(z * self.std + self.mean)

    def encode(self, frames: U8) -> F32:
        return torch_encode(frames, self.size, self.batch, self.device, self._enc)

    def decode(self, latents: F32) -> U8:
        return torch_decode(np.asarray(latents, np.float32), self.size, self.batch, self.device, self._dec)


@dataclass
class TrainResult:
    out_dir: Path
    frames: int
    seconds: float
    loss_history: list[dict[str, float]] = field(default_factory=list)


def training_frames(root: Path, size: int, sides: Sequence[str], max_frames: int | None,
                    episodes: Sequence[int] | None = None) -> U8:
    """Tactile frames of the sides asked, resized to size x size: all, or about `max_frames` taken with an
    even stride over every episode (no frame of the cap is spent on one episode alone)."""
    from tactool.latent.selection import episode_rows, iter_tactile, tactile_keys

    tactile_keys(root, sides)
    total = sum(int(r["length"]) for r in episode_rows(root, episodes)) * len(sides)
    every = 1 if max_frames is None else max(1, -(-total // max_frames))
    parts = [resize_frames(f, size) for _, _, _, f in iter_tactile(root, sides=sides, episodes=episodes,
                                                                   every=every)]
    frames = np.concatenate(parts) if parts else np.zeros((0, size, size, 3), np.uint8)
    if max_frames is not None and len(frames) > max_frames:
        frames = frames[np.round(np.linspace(0, len(frames) - 1, max_frames)).astype(np.int64)]
    if len(frames) < 2:
        raise TactoolError(f"{root}: {len(frames)} tactile frames; training needs at least 2")
    return frames


def train_vae(dataset_root: Path | str, out_dir: Path | str, *, epochs: int = 30, batch: int = 32,
              lr: float = 2e-3, kl_weight: float = 1e-2, size: int = 64, latent_channels: int = 8,
              channels: Sequence[int] = VAEConfig.channels,
              seed: int = 0, sides: Sequence[str] = ("left", "right"), max_frames: int | None = 20000,
              episodes: Sequence[int] | None = None, threads: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> TrainResult:
    """Train a tactool VAE on the dataset's tactile frames and write its checkpoint into `out_dir`.

    Deterministic: the same seed, data, settings and thread count give the same weights bit for bit on
    one machine (torch's RNG is seeded inside a forked RNG state, so the caller's is untouched; shuffling
    and posterior noise use seeded generators; deterministic algorithms are on while training). `threads`
    is torch's thread count while training (None: the current one), recorded in the config and restored
    afterwards: CPU kernels sum in another order with another count, so reproduce with the same one.
    `progress(done, total)` counts optimisation steps.

    The default kl_weight (1e-2 of per-value KL against per-value MSE) is a strong prior on purpose: it
    leaves the latent room for the dominant variation of tactile frames (the imprint) rather than gel
    detail; on tactool's synthetic data 1e-3 separated contact frames markedly worse.
    """
    import time

    import torch

    from tactool.latent.cache import dataset_fingerprint

    root = Path(dataset_root)
    out = Path(out_dir)
    threads = torch.get_num_threads() if threads is None else threads
    if epochs < 1 or batch < 1 or lr <= 0 or kl_weight < 0 or threads < 1:
        raise ValueError("epochs, batch and threads must be >= 1, lr > 0 and kl_weight >= 0")
    arch = VAEConfig(size=size, latent_channels=latent_channels, channels=tuple(channels))
    t0 = time.perf_counter()
    data = training_frames(root, size, sides, max_frames, episodes)
    x_all = torch.from_numpy(data).permute(0, 3, 1, 2).contiguous()  # (N, 3, S, S) uint8
    n = len(x_all)
    steps = epochs * (-(-n // batch))
    history: list[dict[str, float]] = []
    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = build_model(arch)
            opt = torch.optim.Adam(model.parameters(), lr=lr)
            gen = torch.Generator().manual_seed(seed)
            order_rng = np.random.default_rng(seed)
            done = 0
            for epoch in range(epochs):
                model.train()
                sums = np.zeros(3)
                for sl in _batches(order_rng.permutation(n), batch):
                    x = x_all[sl].float().div_(127.5).sub_(1.0)
                    mu, logvar = model.moments(x)
                    z = mu + torch.exp(0.5 * logvar) * torch.randn(mu.shape, generator=gen)
                    recon = torch.mean((model.decode(z) - x) ** 2)
                    kl = 0.5 * torch.mean(mu * mu + logvar.exp() - 1.0 - logvar)
                    loss = recon + kl_weight * kl
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    sums += np.array([loss.item(), recon.item(), kl.item()]) * len(sl)
                    done += 1
                    if progress is not None:
                        progress(done, steps)
                history.append({"epoch": epoch + 1, "loss": float(sums[0] / n), "recon": float(sums[1] / n),
                                "kl": float(sums[2] / n)})
            model.eval()
            mean, std = _latent_stats(model, x_all)
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)
    seconds = time.perf_counter() - t0
    cfg: CheckpointConfig = {
        "format": FORMAT, "version": VERSION,
        "arch": {**asdict(arch), "channels": list(arch.channels)},
        "latents_mean": mean, "latents_std": std,
        "training": {"epochs": epochs, "batch": batch, "lr": lr, "kl_weight": kl_weight, "seed": seed,
                     "threads": threads, "sides": list(sides), "max_frames": max_frames, "frames": n},
        "dataset": {"path": str(root.resolve()), "fingerprint": dataset_fingerprint(root),
                    "episodes": None if episodes is None else sorted(int(e) for e in episodes)},
        "loss_history": history, "seconds": round(seconds, 3),
    }
    _save(out, model, cfg)
    return TrainResult(out, n, seconds, history)


def _batches(order: Any, batch: int) -> list[Any]:
    import torch

    idx = torch.from_numpy(np.asarray(order, np.int64))
    return [idx[s:s + batch] for s in range(0, len(idx), batch)]


def _latent_stats(model: Any, x_all: Any, batch: int = 256) -> tuple[list[float], list[float]]:
    """Per-channel mean and std of the posterior means of the training frames."""
    import torch

    with torch.inference_mode():
        mus = [model.moments(x_all[s:s + batch].float().div_(127.5).sub_(1.0))[0]
               for s in range(0, len(x_all), batch)]
    mu = torch.cat(mus).double()  # (N, C, h, w)
    mean = mu.mean(dim=(0, 2, 3))
    std = mu.std(dim=(0, 2, 3)).clamp_min(1e-6)
    return [float(v) for v in mean], [float(v) for v in std]


def _save(out: Path, model: Any, cfg: CheckpointConfig) -> None:
    from safetensors.torch import save_file

    from tactool.files import atomic_path, write_text

    with atomic_path(out / WEIGHTS) as tmp:
        save_file({k: v.detach().contiguous() for k, v in model.state_dict().items()}, str(tmp))
    write_text(out / CONFIG, json.dumps(cfg, indent=1) + "\n")
