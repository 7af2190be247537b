"""Downsampled raw pixels: the baseline the paper argues against. Frames are resized to size x size like
every encoder's input, then area-averaged to side x side (default 32, so 3 x 32 x 32 = 3072 values) and
scaled to [0, 1]. No model, no torch."""

from __future__ import annotations

import numpy as np

from tactool.latent.base import DEFAULT_SIZE, F32, U8, check_frames, resize_frames

DEFAULT_SIDE = 32


class PixelEncoder:
    name = "pixels"
    can_decode = True

    def __init__(self, size: int = DEFAULT_SIZE, side: int = DEFAULT_SIDE, batch: int = 256) -> None:
        if not 1 <= side <= size:
            raise ValueError(f"pixels side must be in [1, size={size}], got {side}")
        self.size, self.side, self.batch = int(size), int(side), int(batch)
        self.key = f"pixels-s{self.side}-{self.size}"
        self.latent_shape = (3, self.side, self.side)

    def encode(self, frames: U8) -> F32:
        small = resize_frames(resize_frames(check_frames(frames), self.size), self.side)
        return np.ascontiguousarray(small.transpose(0, 3, 1, 2), dtype=np.float32) / np.float32(255.0)

    def decode(self, latents: F32) -> U8:
        import cv2

        z = np.asarray(latents, np.float32)
        img = np.clip(np.rint(z.transpose(0, 2, 3, 1) * 255.0), 0, 255).astype(np.uint8)
        out = np.empty((len(img), self.size, self.size, 3), np.uint8)
        for i, f in enumerate(img):
            out[i] = cv2.resize(f, (self.size, self.size), interpolation=cv2.INTER_LINEAR)
        return out
