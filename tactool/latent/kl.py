"""Any diffusers AutoencoderKL (Stable Diffusion, SDXL, FLUX VAEs...) from a local path as an image encoder.

The latent is the posterior mean scaled as the model's pipelines do: (mean - shift_factor) * scaling_factor
(shift 0 when the config has none): (latent_channels, H/f, W/f) with f = 2^(blocks - 1), e.g. 4 x 28 x 28
for an SD VAE at 224. `decode` inverts the scaling.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tactool.errors import TactoolError
from tactool.latent.base import F32, U8, torch_decode, torch_encode
from tactool.latent.diffusers_io import load_autoencoder


def _convert(state: dict[str, Any], cfg: dict[str, Any]) -> dict[str, Any]:
    from diffusers.loaders.single_file_utils import convert_ldm_vae_checkpoint

    out: dict[str, Any] = convert_ldm_vae_checkpoint(state, cfg)
    return out


class KLEncoder:
    name = "diffusers-kl"
    can_decode = True

    def __init__(self, weights: Path, size: int = 224, device: str = "cpu", batch: int = 8) -> None:
        from diffusers import AutoencoderKL

        loaded = load_autoencoder(weights, AutoencoderKL, device, convert=_convert)
        self.vae = loaded.model
        cfg = self.vae.config
        self.scale = float(cfg.scaling_factor if cfg.scaling_factor is not None else 1.0)
        self.shift = float(getattr(cfg, "shift_factor", None) or 0.0)
        if self.scale <= 0:
            raise TactoolError(f"{loaded.source}: scaling_factor must be positive, got {self.scale}")
        self.factor = 2 ** (len(cfg.block_out_channels) - 1)
        if size % self.factor:
            raise TactoolError(f"input size {size} must be a multiple of the VAE's downsampling {self.factor}")
        self.size, self.batch, self.device = int(size), int(batch), device
        self.key = f"diffusers-kl-{loaded.digest}-{self.size}"
        c = int(cfg.latent_channels)
        self.latent_shape = (c, self.size // self.factor, self.size // self.factor)

    def _enc(self, x: Any) -> Any:
        return (self.vae.encode(x).latent_dist.mean - self.shift) * self.scale

    def _dec(self, z: Any) -> Any:
        return self.vae.decode(z / self.scale + self.shift).sample

    def encode(self, frames: U8) -> F32:
        return torch_encode(frames, self.size, self.batch, self.device, self._enc)

    def decode(self, latents: F32) -> U8:
        return torch_decode(np.asarray(latents, np.float32), self.size, self.batch, self.device, self._dec)
