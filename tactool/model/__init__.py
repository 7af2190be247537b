"""The tactile world action model: attention (CASA), DiT, diffusion, data, training."""
