"""What every image encoder shares: the Encoder Protocol, the frame and latent array types, and the helpers
the encoders are built from (frame checks, INTER_AREA resizing, batching, torch encode/decode loops,
weight digests).

Encoders map uint8 RGB frames (N, H, W, 3) to float32 spatial latents (N, C, h, w). Callers flatten them
for t-SNE and the separability metrics; the world model keeps the spatial layout.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]

DEFAULT_SIZE = 224  # the paper's (and the authors' code's) tactile input side


@runtime_checkable
class Encoder(Protocol):
    """An image encoder. `key` is stable across runs and changes with the weights, config or input size,
    so it can key a cache. `decode` is available where `can_decode` is True."""

    name: str
    key: str
    size: int
    can_decode: bool

    def encode(self, frames: U8) -> F32:
        """(N, H, W, 3) uint8 RGB -> (N, C, h, w) float32; frames are resized to size x size first."""
        ...

    def decode(self, latents: F32) -> U8:
        """(N, C, h, w) float32 -> (N, size, size, 3) uint8 RGB."""
        ...


def check_frames(frames: Any) -> U8:
    arr = np.asarray(frames)
    if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 (N, H, W, 3) RGB, got {arr.dtype} {arr.shape}")
    return arr


def resize_frames(frames: U8, size: int) -> U8:
    """Every frame to size x size with INTER_AREA (as the authors' code resizes tactile frames)."""
    import cv2

    if frames.shape[1:3] == (size, size):
        return frames
    out = np.empty((len(frames), size, size, 3), dtype=np.uint8)
    for i, f in enumerate(frames):
        out[i] = cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA)
    return out


def batched(n: int, batch: int) -> Iterable[slice]:
    for s in range(0, n, max(1, batch)):
        yield slice(s, min(n, s + batch))


def torch_encode(frames: Any, size: int, batch: int, device: str, fn: Callable[[Any], Any]) -> F32:
    """Resize, scale to [-1, 1] as (B, 3, size, size), run `fn` per batch under inference_mode, stack.
    An empty input gives (0, ...) from a one-frame probe, so callers always see the latent shape."""
    import torch

    arr = resize_frames(check_frames(frames), size)
    probe = arr if len(arr) else np.zeros((1, size, size, 3), np.uint8)
    outs: list[F32] = []
    with torch.inference_mode():
        for sl in batched(len(probe), batch):
            x = torch.from_numpy(np.ascontiguousarray(probe[sl])).to(device)
            x = x.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)  # (B, 3, S, S) in [-1, 1]
            outs.append(fn(x).float().cpu().numpy())
    out = np.concatenate(outs).astype(np.float32, copy=False)
    return out if len(arr) else out[:0]


def torch_decode(latents: Any, size: int, batch: int, device: str, fn: Callable[[Any], Any]) -> U8:
    """(N, C, h, w) -> `fn` per batch -> images in [-1, 1] (B, 3, S, S) -> uint8 (N, S, S, 3)."""
    import torch

    z = np.asarray(latents, dtype=np.float32)
    if z.ndim != 4:
        raise ValueError(f"latents must be (N, C, h, w), got {z.shape}")
    outs: list[U8] = []
    with torch.inference_mode():
        for sl in batched(len(z), batch):
            img = fn(torch.from_numpy(np.ascontiguousarray(z[sl])).to(device)).float().clamp(-1.0, 1.0)
            outs.append(((img + 1.0) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy())
    return np.concatenate(outs) if outs else np.zeros((0, size, size, 3), np.uint8)


def files_digest(paths: Iterable[Path], extra: str = "") -> str:
    """sha256 (16 hex digits) over the contents of weight/config files, so a changed file changes the key."""
    h = hashlib.sha256(extra.encode())
    for p in sorted(paths):
        h.update(p.name.encode())
        with p.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]
