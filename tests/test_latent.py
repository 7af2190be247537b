"""tactool.latent: encoders (a tiny random Wan VAE and AutoencoderKL stand in for pretrained weights),
the latent cache, tactool's own VAE, dataset encoding to parquet, and separability in latent vs pixel space."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tactool.errors import DatasetError, TactoolError
from tactool.latent import ENCODER_NAMES, Encoder, make_encoder
from tactool.latent.cache import LatentCache, dataset_fingerprint
from tactool.latent.encode import (
    encode_dataset,
    label_values,
    quantile_bins,
    read_latents,
    write_latents,
)
from tactool.latent.separability import compare_with_pixels, separability
from tactool.latent.tactile_vae import load_tactile_vae, train_vae


def _frames(n: int = 3, h: int = 40, w: int = 30, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def tiny_wan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A randomly initialised AutoencoderKLWan (2x downsampling, z_dim 4) saved as a diffusers folder."""
    import torch
    from diffusers import AutoencoderKLWan

    torch.manual_seed(0)
    vae = AutoencoderKLWan(base_dim=8, z_dim=4, dim_mult=[1, 2], num_res_blocks=1, temperal_downsample=[False],
                           latents_mean=[0.1, -0.2, 0.3, 0.0], latents_std=[0.5, 2.0, 1.0, 4.0])
    out = tmp_path_factory.mktemp("wan") / "vae"
    vae.save_pretrained(out)  # type: ignore[attr-defined]
    return out


@pytest.fixture(scope="module")
def tiny_kl(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch
    from diffusers import AutoencoderKL

    torch.manual_seed(0)
    vae = AutoencoderKL(block_out_channels=(8, 16), down_block_types=("DownEncoderBlock2D",) * 2,
                        up_block_types=("UpDecoderBlock2D",) * 2, latent_channels=4, norm_num_groups=4,
                        layers_per_block=1, scaling_factor=0.5, shift_factor=0.1)
    out = tmp_path_factory.mktemp("kl") / "vae"
    vae.save_pretrained(out)  # type: ignore[attr-defined]
    return out


def test_wan_encoder_end_to_end(tiny_wan: Path, tmp_path: Path) -> None:
    import torch
    from diffusers import AutoencoderKLWan

    enc = make_encoder("wan", weights=tiny_wan, size=32, batch=2)
    assert isinstance(enc, Encoder) and enc.name == "wan" and enc.can_decode and enc.size == 32
    frames = _frames()
    z = enc.encode(frames)
    assert z.shape == (3, 4, 16, 16) and z.dtype == np.float32
    np.testing.assert_array_equal(enc.encode(frames), z)  # deterministic
    np.testing.assert_allclose(make_encoder("wan", weights=tiny_wan, size=32, batch=8).encode(frames), z,
                               atol=1e-5)  # batching does not change the result
    # The posterior mean of the one-frame video, normalised with the config's mean/std.
    import cv2

    ref = AutoencoderKLWan.from_pretrained(tiny_wan, low_cpu_mem_usage=False).eval()
    x = np.stack([cv2.resize(f, (32, 32), interpolation=cv2.INTER_AREA) for f in frames])
    xt = torch.from_numpy(x).permute(0, 3, 1, 2).float() / 127.5 - 1.0
    with torch.inference_mode():
        mu = ref.encode(xt[:, :, None]).latent_dist.mean[:, :, 0].numpy()
    mean = np.array([0.1, -0.2, 0.3, 0.0], np.float32).reshape(1, 4, 1, 1)
    std = np.array([0.5, 2.0, 1.0, 4.0], np.float32).reshape(1, 4, 1, 1)
    np.testing.assert_allclose(z, (mu - mean) / std, rtol=1e-4, atol=1e-5)
    img = enc.decode(z)
    assert img.shape == (3, 32, 32, 3) and img.dtype == np.uint8
    assert enc.encode(frames[:0]).shape == (0, 4, 16, 16)
    # The key follows the weights and the size; the same files give the same key.
    assert enc.key == make_encoder("wan", weights=tiny_wan, size=32).key
    assert enc.key != make_encoder("wan", weights=tiny_wan, size=64).key
    # One .safetensors file with its config.json beside it loads the same model.
    single = tmp_path / "single"
    single.mkdir()
    shutil.copy(tiny_wan / "config.json", single / "config.json")
    shutil.copy(tiny_wan / "diffusion_pytorch_model.safetensors", single / "wan_vae.safetensors")
    np.testing.assert_allclose(make_encoder("wan", weights=single / "wan_vae.safetensors", size=32).encode(frames),
                               z, atol=1e-5)
    # Without a config, a single file is taken as the full Wan 2.1 VAE, which these weights are not.
    (single / "config.json").unlink()
    with pytest.raises(TactoolError, match="do not fit"):
        make_encoder("wan", weights=single / "wan_vae.safetensors")


def test_diffusers_kl_encoder(tiny_kl: Path) -> None:
    import cv2
    import torch
    from diffusers import AutoencoderKL

    enc = make_encoder("diffusers-kl", weights=tiny_kl, size=32)
    frames = _frames(seed=1)
    z = enc.encode(frames)
    assert z.shape == (3, 4, 16, 16) and z.dtype == np.float32
    ref = AutoencoderKL.from_pretrained(tiny_kl, low_cpu_mem_usage=False).eval()
    x = np.stack([cv2.resize(f, (32, 32), interpolation=cv2.INTER_AREA) for f in frames])
    with torch.inference_mode():
        mu = ref.encode(torch.from_numpy(x).permute(0, 3, 1, 2).float() / 127.5 - 1.0).latent_dist.mean.numpy()
    np.testing.assert_allclose(z, (mu - 0.1) * 0.5, rtol=1e-4, atol=1e-5)
    assert enc.decode(z).shape == (3, 32, 32, 3)
    assert enc.key.startswith("diffusers-kl-") and enc.key.endswith("-32")


def test_pixels_encoder() -> None:
    enc = make_encoder("pixels")
    frames = _frames(n=2, h=175, w=100)
    z = enc.encode(frames)
    assert enc.size == 224 and z.shape == (2, 3, 32, 32) and z.dtype == np.float32
    assert z.min() >= 0.0 and z.max() <= 1.0
    flat = np.full((1, 50, 70, 3), 51, np.uint8)
    np.testing.assert_allclose(enc.encode(flat), 0.2, atol=1e-6)
    assert enc.decode(enc.encode(flat)).shape == (1, 224, 224, 3)
    small = make_encoder("pixels", side=8, size=64)
    assert small.encode(frames).shape == (2, 3, 8, 8) and small.key == "pixels-s8-64"


def test_encoder_errors(tmp_path: Path, tiny_kl: Path) -> None:
    with pytest.raises(TactoolError, match=r"unknown encoder 'vqvae'.*wan, diffusers-kl, tactool, pixels"):
        make_encoder("vqvae")
    assert ENCODER_NAMES == ("wan", "diffusers-kl", "tactool", "pixels")
    with pytest.raises(TactoolError, match="'wan' needs --weights"):
        make_encoder("wan")
    with pytest.raises(TactoolError, match="does not exist"):
        make_encoder("diffusers-kl", weights=tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(TactoolError, match=r"config\.json \+ diffusion_pytorch_model\.safetensors"):
        make_encoder("wan", weights=empty)
    pickled = tmp_path / "pickled"
    pickled.mkdir()
    shutil.copy(tiny_kl / "config.json", pickled / "config.json")
    (pickled / "diffusion_pytorch_model.bin").write_bytes(b"\x80\x04")
    with pytest.raises(TactoolError, match="only pickled weights"):
        make_encoder("diffusers-kl", weights=pickled)
    with pytest.raises(TactoolError, match="pickled weights are not loaded"):
        make_encoder("wan", weights=pickled / "diffusion_pytorch_model.bin")
    with pytest.raises(TactoolError, match="AutoencoderKL, not an AutoencoderKLWan"):
        make_encoder("wan", weights=tiny_kl)
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a safetensors file")
    with pytest.raises(TactoolError, match=r"not a readable \.safetensors"):
        make_encoder("wan", weights=broken)
    with pytest.raises(TactoolError, match=r"model\.safetensors \+ config\.json"):
        make_encoder("tactool", weights=empty)
    with pytest.raises(TactoolError, match="takes no --weights"):
        make_encoder("pixels", weights=empty)


class Counting:
    """An encoder wrapper that counts the frames it is asked to encode."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.frames = inner, 0
        self.name, self.key, self.size, self.can_decode = inner.name, inner.key, inner.size, inner.can_decode

    def encode(self, frames: np.ndarray) -> np.ndarray:
        self.frames += len(frames)
        out: np.ndarray = self.inner.encode(frames)
        return out

    def decode(self, latents: np.ndarray) -> np.ndarray:
        out: np.ndarray = self.inner.decode(latents)
        return out


def test_cache(small_dataset: Path, tmp_path: Path) -> None:
    cache = LatentCache(tmp_path / "cache")
    enc = Counting(make_encoder("pixels", size=64, side=8))
    kw: dict[str, Any] = {"episodes": [0, 1], "every": 4, "cache": cache}
    first = encode_dataset(small_dataset, enc, **kw)
    n = len(first)
    assert n > 0 and enc.frames == n and first.computed == n
    again = encode_dataset(small_dataset, enc, **kw)
    assert enc.frames == n and again.computed == 0  # nothing computed the second time
    np.testing.assert_array_equal(again.latents, first.latents)
    # Asking for more frames computes only those not cached yet.
    more = encode_dataset(small_dataset, enc, **{**kw, "every": 2})
    assert more.computed == len(more) - n and enc.frames == len(more)
    sel = np.isin(more.frame_index, first.frame_index)
    np.testing.assert_array_equal(more.latents[sel], first.latents)
    # A damaged cache file is ignored and rewritten, never a crash.
    fp = dataset_fingerprint(small_dataset)
    bad = cache.path(fp, enc.key, 0, "observation.tactile.left")
    assert bad.is_file()
    bad.write_bytes(b"garbage")
    fixed = encode_dataset(small_dataset, enc, **kw)
    np.testing.assert_array_equal(fixed.latents, first.latents)
    assert 0 < fixed.computed < n and bad in cache.rejected
    assert cache.get(fp, enc.key, 0, "observation.tactile.left") is not None
    # A changed dataset (a rewritten video) has another fingerprint: everything is computed again.
    copy = tmp_path / "ds"
    shutil.copytree(small_dataset, copy)
    assert dataset_fingerprint(copy) == fp  # copytree keeps mtimes: same frames, same cache
    video = next((copy / "videos" / "observation.tactile.left").rglob("*.mp4"))
    st = video.stat()
    os.utime(video, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert dataset_fingerprint(copy) != fp
    assert encode_dataset(copy, enc, **kw).computed == n
    # The cache never lives inside the dataset.
    with pytest.raises(TactoolError, match="must not be inside the dataset"):
        encode_dataset(copy, enc, episodes=[0], every=30, cache=copy / "cache")
    assert not (copy / "cache").exists()


def test_train_vae_deterministic_and_checkpoint(small_dataset: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file

    kw: dict[str, Any] = {"epochs": 2, "batch": 16, "max_frames": 48, "seed": 3, "size": 32, "threads": 2}
    steps: list[tuple[int, int]] = []
    res = train_vae(small_dataset, tmp_path / "a", progress=lambda d, t: steps.append((d, t)), **kw)
    train_vae(small_dataset, tmp_path / "b", **kw)
    train_vae(small_dataset, tmp_path / "c", **{**kw, "seed": 4})
    a, b, c = (load_file(str(tmp_path / x / "model.safetensors")) for x in "abc")
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)  # same seed: same weights
    assert any(not bool((a[k] == c[k]).all()) for k in a)
    assert res.frames == 48 and steps[-1] == (6, 6) and len(res.loss_history) == 2
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())
    assert cfg["format"] == "tactool-vae" and cfg["arch"]["size"] == 32 and cfg["training"]["seed"] == 3
    assert cfg["dataset"]["fingerprint"] == dataset_fingerprint(small_dataset)
    assert [h["epoch"] for h in cfg["loss_history"]] == [1, 2]
    model, loaded, _ = load_tactile_vae(tmp_path / "a")
    assert loaded == cfg and not model.training
    enc = make_encoder("tactool", weights=tmp_path / "a")
    z = enc.encode(_frames(n=2, h=175, w=100))
    assert enc.size == 32 and z.shape == (2, 8, 2, 2) and enc.decode(z).shape == (2, 32, 32, 3)
    assert enc.key != make_encoder("tactool", weights=tmp_path / "c").key
    with pytest.raises(TactoolError, match="trained at 32x32"):
        make_encoder("tactool", weights=tmp_path / "a", size=224)
    (tmp_path / "b" / "config.json").write_text("{}")
    with pytest.raises(TactoolError, match="not a tactool VAE config"):
        make_encoder("tactool", weights=tmp_path / "b")
    (tmp_path / "c" / "model.safetensors").write_bytes(b"xx")
    with pytest.raises(TactoolError, match="weights do not load"):
        make_encoder("tactool", weights=tmp_path / "c")


def test_encode_write_read_roundtrip(small_dataset: Path, tmp_path: Path) -> None:
    enc = make_encoder("pixels", size=32, side=4)
    table = encode_dataset(small_dataset, enc, every=10, cache=False)
    assert table.latent_shape == (3, 4, 4) and set(table.side.tolist()) == {"left", "right"}
    assert set(table.episode_index.tolist()) == {0, 1, 2, 3}
    assert set(table.labels["phase"].tolist()) <= {"approach", "contact", "release"}
    assert "contact" in table.labels["phase"].tolist()
    assert table.labels["task"][0] == "peel the cucumber" and np.isfinite(table.labels["gate"]).all()
    path = write_latents(table, tmp_path / "latents.parquet")
    back = read_latents(path)
    np.testing.assert_array_equal(back.latents, table.latents)
    np.testing.assert_array_equal(back.frame_index, table.frame_index)
    assert back.side.tolist() == table.side.tolist() and back.encoder_key == enc.key
    assert back.dataset == str(small_dataset) and back.keys == table.keys and back.size == 32
    for name in ("task", "phase", "gate"):
        np.testing.assert_array_equal(back.labels[name], table.labels[name])
    import pyarrow.parquet as pq

    schema = pq.read_schema(path)
    import pyarrow as pa

    assert pa.types.is_list(schema.field("latent").type) and schema.field("latent").type.value_type == pa.float32()
    assert json.loads(schema.metadata[b"tactool.latents"])["shape"] == [3, 4, 4]
    # Labels: built-ins, numeric features (one value of a vector by index or by name), quantile classes.
    assert label_values(back, small_dataset, "episode").tolist() == back.episode_index.tolist()
    np.testing.assert_allclose(label_values(back, small_dataset, "observation.contact.gate"), table.labels["gate"])
    width = label_values(back, small_dataset, "observation.state[gripper_width]")
    names = json.loads((small_dataset / "meta" / "info.json").read_text())["features"]["observation.state"]["names"]
    np.testing.assert_array_equal(width, label_values(back, small_dataset,
                                                      f"observation.state[{names.index('gripper_width')}]"))
    with pytest.raises(DatasetError, match=r"holds \d+ values; pick one as observation.state\[i\]"):
        label_values(back, small_dataset, "observation.state")
    with pytest.raises(DatasetError, match="no numeric feature"):
        label_values(back, small_dataset, "observation.nothing")
    bins = quantile_bins(width, 4)
    assert 2 <= len(set(bins.tolist())) <= 4 and all(b.startswith("q") for b in bins)
    with pytest.raises(DatasetError, match="not a tactool latents file"):
        read_latents(small_dataset / "meta" / "tactool" / "phases.parquet")


def test_separability_metrics() -> None:
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(6), 40)
    labels = np.tile(np.repeat(["a", "b"], 20), 6)
    apart = rng.normal(0, 1, (240, 10)) + (labels == "b")[:, None] * 6.0
    s = separability(apart, labels, groups, seed=0)
    assert s["knn_accuracy"] == 1.0 and s["silhouette"] > 0.5 and s["chance"] == 0.5 and s["folds"] == 5
    mixed = separability(rng.normal(0, 1, (240, 10)), labels, groups, seed=0)
    assert abs(mixed["knn_accuracy"] - 0.5) < 0.15 and abs(mixed["silhouette"]) < 0.05
    assert separability(apart, labels, groups, seed=0) == s  # deterministic
    one = separability(apart, np.full(240, "a"), groups)
    assert one["knn_accuracy"] is None and one["notes"]
    binned = separability(apart, apart[:, 0], groups)  # float labels become quantile classes
    assert len(binned["classes"]) == 4


@pytest.mark.slow
def test_tactool_vae_separates_contact_better_than_pixels(small_dataset: Path, tmp_path: Path) -> None:
    """The issue's claim on synthetic data. Labels: the contact phase (imprint moving on the gel) against
    the rest. Approach and release frames both show an untouched gel, so the three phases cannot all be
    told apart from one frame; contact vs no contact can. Both spaces see the same 64x64 inputs; the
    pixel space is those frames area-averaged to 32x32. Held-out episodes mean held-out gels (each
    synthetic episode has its own gel shading, marker grid and imprint size), which is what pixel
    distances mostly measure. Across training seeds 0-3 the VAE's silhouette was 0.16-0.21 against 0.10
    and its k-NN accuracy on raw distances 0.90-0.93 against 0.84; standardised k-NN was 0.70-0.86
    against 0.70, so that one is only required not to be worse."""
    res = train_vae(small_dataset, tmp_path / "vae", epochs=8, seed=0, threads=2)
    assert res.loss_history[-1]["recon"] < res.loss_history[0]["recon"]
    table = encode_dataset(small_dataset, make_encoder("tactool", weights=tmp_path / "vae"), cache=False)
    phase = label_values(table, small_dataset, "phase")
    contact = np.where(phase == "contact", "contact", "no contact")
    std = compare_with_pixels(table, small_dataset, contact, cache=tmp_path / "cache")
    raw = compare_with_pixels(table, small_dataset, contact, cache=tmp_path / "cache", standardize=False)
    vae, pix = std["latent"], std["pixels"]
    assert vae["silhouette"] > pix["silhouette"] + 0.04
    assert raw["latent"]["knn_accuracy"] > raw["pixels"]["knn_accuracy"] + 0.03
    assert vae["knn_accuracy"] >= pix["knn_accuracy"] - 0.01
    assert raw["latent"]["knn_accuracy"] > vae["chance"] + 0.2
