"""The encoder registry: each encoder name mapped to the constructor of its class, and `make_encoder`,
which builds the encoder of a name from a local weights path.

The constructors import their encoder's module when called, so importing this module (as `tactool --help`
does through the CLI) loads neither torch nor diffusers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tactool.errors import TactoolError
from tactool.latent.base import DEFAULT_SIZE, Encoder


def _wan(weights: Path, size: int | None, device: str, batch: int | None) -> Encoder:
    from tactool.latent.wan import WanEncoder

    return WanEncoder(weights, size=size or DEFAULT_SIZE, device=device, batch=batch or 8)


def _kl(weights: Path, size: int | None, device: str, batch: int | None) -> Encoder:
    from tactool.latent.kl import KLEncoder

    return KLEncoder(weights, size=size or DEFAULT_SIZE, device=device, batch=batch or 8)


def _tactool(weights: Path, size: int | None, device: str, batch: int | None) -> Encoder:
    from tactool.latent.tactile_vae import TactileVAEEncoder

    # size None: the checkpoint's own input size
    return TactileVAEEncoder(weights, size=size, device=device, batch=batch or 128)


def _pixels(size: int | None, batch: int | None, **options: Any) -> Encoder:
    from tactool.latent.pixels import PixelEncoder

    return PixelEncoder(size=size or DEFAULT_SIZE, batch=batch or 256, **options)


@dataclass(frozen=True)
class WeightedEncoder:
    """An encoder whose model is read from local weights."""

    weights: str  # what --weights must be, for the error messages
    build: Callable[[Path, int | None, str, int | None], Encoder]  # (weights, size, device, batch)


WEIGHTED: dict[str, WeightedEncoder] = {
    "wan": WeightedEncoder("a local AutoencoderKLWan folder or .safetensors file", _wan),
    "diffusers-kl": WeightedEncoder("a local AutoencoderKL folder or .safetensors file", _kl),
    "tactool": WeightedEncoder("a folder written by `tactool latent train-vae` (model.safetensors + config.json)",
                               _tactool),
}
ENCODER_NAMES: tuple[str, ...] = (*WEIGHTED, "pixels")


def make_encoder(name: str, weights: Path | str | None = None, size: int | None = None, device: str = "cpu",
                 batch: int | None = None, **options: Any) -> Encoder:
    """The encoder `name` (one of ENCODER_NAMES). `weights` is required for wan, diffusers-kl and tactool
    and is only ever read from disk. `size` None takes the encoder's default: 224 for wan, diffusers-kl and
    pixels; the checkpoint's own size for tactool. `batch` None takes the encoder's default. `options`:
    pixels takes `side` (default 32)."""
    if name not in ENCODER_NAMES:
        raise TactoolError(f"unknown encoder {name!r}; expected one of {', '.join(ENCODER_NAMES)}")
    if name == "pixels":
        if weights is not None:
            raise TactoolError("the pixels encoder takes no --weights")
        if set(options) - {"side"}:
            raise TactoolError(f"the pixels encoder takes only the option side, not {', '.join(sorted(options))}")
        return _pixels(size, batch, **options)
    if options:
        raise TactoolError(f"encoder {name!r} takes no options {', '.join(sorted(options))}")
    enc = WEIGHTED[name]
    if weights is None:
        raise TactoolError(f"encoder {name!r} needs --weights: {enc.weights}")
    path = Path(weights).expanduser()
    if not path.exists():
        raise TactoolError(f"{path}: --weights for encoder {name!r} does not exist ({enc.weights})")
    return enc.build(path, size, device, batch)
