"""Loading a diffusers autoencoder from a local path only: a model folder (config.json +
diffusion_pytorch_model.safetensors), a pipeline folder holding one in vae/, or a single .safetensors file
(diffusers or original key layout). Pickled weights (.bin, .pth, .ckpt) are refused: loading them runs code."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tactool.errors import TactoolError, one_line
from tactool.latent.base import files_digest

WEIGHTS = "diffusion_pytorch_model.safetensors"
PICKLE_SUFFIXES = (".bin", ".pth", ".pt", ".ckpt")


@dataclass(frozen=True)
class Loaded:
    model: Any  # the diffusers ModelMixin, in eval mode
    digest: str  # of the config and weight files
    source: Path


def _expected(cls_name: str) -> str:
    return (f"an {cls_name} folder (config.json + {WEIGHTS}), a pipeline folder with vae/, "
            "or a single .safetensors file")


def _read_config(path: Path, cls_name: str) -> dict[str, Any]:
    try:
        cfg: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise TactoolError(f"{path}: cannot read the model config: {one_line(str(err))}") from err
    found = cfg.get("_class_name")
    if found is not None and found != cls_name:
        raise TactoolError(f"{path}: the config is of a {found}, not an {cls_name}")
    return cfg


def load_autoencoder(path: Path, cls: Any, device: str, *, default_config: dict[str, Any] | None = None,
                     convert: Callable[[dict[str, Any], dict[str, Any]], dict[str, Any]] | None = None) -> Loaded:
    """The model of class `cls` at `path`. A single file takes the config.json beside it, else
    `default_config` (None: the file alone is an error); `convert` maps original key names to diffusers'."""
    name = cls.__name__
    if path.is_dir():
        return _load_folder(path, cls, device)
    if path.suffix in PICKLE_SUFFIXES:
        raise TactoolError(f"{path}: pickled weights are not loaded (they can run code); convert them to "
                           f".safetensors or give {_expected(name)}")
    if path.suffix != ".safetensors":
        raise TactoolError(f"{path}: not a model file; expected {_expected(name)}")
    side = path.parent / "config.json"
    if side.is_file():
        cfg = _read_config(side, name)
        digest_files = [path, side]
    elif default_config is not None:
        cfg, digest_files = dict(default_config), [path]
    else:
        raise TactoolError(f"{path}: a single {name} file needs its config.json beside it; "
                           f"or give {_expected(name)}")
    return _load_file(path, cls, cfg, device, convert, digest_files)


def _load_folder(path: Path, cls: Any, device: str) -> Loaded:
    name = cls.__name__
    folder = path if (path / "config.json").is_file() else path / "vae"
    if not (folder / "config.json").is_file():
        raise TactoolError(f"{path}: holds no loadable model; expected {_expected(name)}")
    _read_config(folder / "config.json", name)
    shards = sorted(folder.glob("*.safetensors"))
    if not shards:
        pickles = [p.name for p in folder.iterdir() if p.suffix in PICKLE_SUFFIXES]
        what = f"only pickled weights ({', '.join(pickles)}), which are not loaded" if pickles else "no weights"
        raise TactoolError(f"{folder}: {what}; expected config.json + {WEIGHTS}")
    try:
        # low_cpu_mem_usage=False: the accelerate-free path, without diffusers warning that it is missing.
        model = cls.from_pretrained(str(folder), local_files_only=True, use_safetensors=True,
                                    low_cpu_mem_usage=False)
    except (OSError, ValueError, RuntimeError, KeyError, TypeError) as err:
        raise TactoolError(f"{folder}: cannot load the {name}: {one_line(str(err))}") from err
    return Loaded(model.to(device).eval(), files_digest([folder / "config.json", *shards]), folder)


def _load_file(path: Path, cls: Any, cfg: dict[str, Any], device: str,
               convert: Callable[[dict[str, Any], dict[str, Any]], dict[str, Any]] | None,
               digest_files: list[Path]) -> Loaded:
    from safetensors.torch import load_file

    name = cls.__name__
    try:
        state: dict[str, Any] = load_file(str(path))
    except Exception as err:  # safetensors raises its own SafetensorError for a damaged file
        raise TactoolError(f"{path}: not a readable .safetensors file: {one_line(str(err))}") from err
    try:
        model = cls.from_config({k: v for k, v in cfg.items() if not k.startswith("_")})
    except (ValueError, TypeError) as err:
        raise TactoolError(f"{path}: the config does not build an {name}: {one_line(str(err))}") from err
    own = set(model.state_dict())
    if set(state) != own and convert is not None:
        try:
            state = convert(state, cfg)
        except (KeyError, ValueError, RuntimeError, IndexError) as err:
            raise TactoolError(f"{path}: weights are neither diffusers' nor the original {name} layout: "
                               f"{one_line(str(err))}") from err
    missing, unexpected = sorted(own - set(state)), sorted(set(state) - own)
    if missing or unexpected:
        raise TactoolError(f"{path}: weights do not fit the {name} config ({len(missing)} missing, e.g. "
                           f"{missing[:2]}; {len(unexpected)} unexpected, e.g. {unexpected[:2]})")
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise TactoolError(f"{path}: weights do not fit the {name} config: {one_line(str(err))}") from err
    return Loaded(model.to(device).eval(), files_digest(digest_files), path)
