"""Latents of tactile images: image encoders behind one Protocol (the Wan 2.1 video VAE and any diffusers
AutoencoderKL from a local path, tactool's own small VAE trained on a dataset, downsampled pixels), an
on-disk latent cache, dataset encoding to parquet with labels, and separability metrics (silhouette,
held-out-episode k-NN) in latent and in pixel space.

Modules import torch, diffusers and scikit-learn inside the functions that need them, so importing this
package is cheap. Nothing here downloads: pretrained weights come from a local path the user gives.
"""

from __future__ import annotations

from tactool.latent.base import DEFAULT_SIZE, Encoder
from tactool.latent.encoders import ENCODER_NAMES, make_encoder

__all__ = ["DEFAULT_SIZE", "ENCODER_NAMES", "Encoder", "make_encoder"]
