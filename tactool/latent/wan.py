"""The Wan 2.1 video VAE (diffusers' AutoencoderKLWan) as a tactile image encoder, as in Dream-Tac.

Each frame is a one-frame video (B, 3, 1, H, W) in [-1, 1]; its latent is the posterior mean, normalised
per channel with the config's latents_mean / latents_std as Wan's pipelines do, so latents are roughly
unit-scale: (z_dim, H/8, W/8), i.e. 16 x 28 x 28 at 224 for Wan 2.1. `decode` inverts both steps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tactool.errors import TactoolError
from tactool.latent.base import F32, U8, torch_decode, torch_encode
from tactool.latent.diffusers_io import load_autoencoder


def _convert(state: dict[str, Any], cfg: dict[str, Any]) -> dict[str, Any]:
    from diffusers.loaders.single_file_utils import convert_wan_vae_to_diffusers

    out: dict[str, Any] = convert_wan_vae_to_diffusers(state)
    return out


class WanEncoder:
    name = "wan"
    can_decode = True

    def __init__(self, weights: Path, size: int = 224, device: str = "cpu", batch: int = 8) -> None:
        from diffusers import AutoencoderKLWan

        # A single original-layout file (e.g. Wan2.1_VAE.safetensors) has no config: the class defaults
        # are Wan 2.1's own architecture and normalisation.
        loaded = load_autoencoder(weights, AutoencoderKLWan, device, default_config={}, convert=_convert)
        self.vae = loaded.model
        cfg = self.vae.config
        z = int(cfg.z_dim)
        mean, std = cfg.latents_mean, cfg.latents_std
        if mean is None or std is None or len(mean) != z or len(std) != z:
            raise TactoolError(f"{loaded.source}: latents_mean/latents_std of the config must each hold "
                               f"z_dim = {z} values")
        if min(std) <= 0:
            raise TactoolError(f"{loaded.source}: latents_std must be positive")
        # Spatial downsampling: one per encoder stage after the first, times the patchify of Wan 2.2's VAE.
        self.factor = 2 ** (len(cfg.dim_mult) - 1) * int(cfg.patch_size or 1)
        if size % self.factor:
            raise TactoolError(f"input size {size} must be a multiple of the VAE's downsampling {self.factor}")
        self.size, self.batch, self.device = int(size), int(batch), device
        self.mean = np.asarray(mean, np.float32).reshape(1, z, 1, 1)
        self.std = np.asarray(std, np.float32).reshape(1, z, 1, 1)
        self.key = f"wan-{loaded.digest}-{self.size}"
        self.latent_shape = (z, self.size // self.factor, self.size // self.factor)

    def _enc(self, x: Any) -> Any:
        mu = self.vae.encode(x[:, :, None]).latent_dist.mean  # (B, z, 1, h, w)
        return mu[:, :, 0]

    def _dec(self, z: Any) -> Any:
        return self.vae.decode(z[:, :, None]).sample[:, :, 0]  # (B, 3, S, S)

    def encode(self, frames: U8) -> F32:
        raw = torch_encode(frames, self.size, self.batch, self.device, self._enc)
        return np.asarray((raw - self.mean) / self.std, dtype=np.float32)

    def decode(self, latents: F32) -> U8:
        z = np.asarray(latents, np.float32) * self.std + self.mean
        return torch_decode(z, self.size, self.batch, self.device, self._dec)
