"""An on-disk latent cache, so a second encoding of the same frames costs nothing and a request for more
frames computes only the missing ones.

Layout: ROOT/<dataset fingerprint>/<encoder key>/episode_<index>.<feature key>.npz, each holding the sorted
frame indices and their latents (plus both keys, checked on read). ROOT is $TACTOOL_CACHE/latents when
TACTOOL_CACHE is set, else $XDG_CACHE_HOME/tactool/latents (~/.cache/tactool/latents). The dataset
fingerprint changes whenever the dataset's frames can have changed (meta/info.json, and the names, sizes
and mtimes of its data, video and episode metadata files) without reading a video. Writes go to a temp
file renamed into place; an unreadable or inconsistent file counts as absent and is rewritten.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import numpy as np
import numpy.typing as npt

from tactool.errors import TactoolError
from tactool.files import atomic_open

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]

FINGERPRINT_DIRS = ("data", "videos", "meta/episodes")


def default_dir() -> Path:
    env = os.environ.get("TACTOOL_CACHE")
    if env:
        return Path(env).expanduser() / "latents"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "tactool" / "latents"


def dataset_fingerprint(root: Path) -> str:
    """sha256 (16 hex digits) of meta/info.json and the (relative path, size, mtime_ns) of every file
    under data/, videos/ and meta/episodes/: any rewrite of a frame file changes it."""
    info = root / "meta" / "info.json"
    try:
        h = hashlib.sha256(info.read_bytes())
    except OSError as err:
        raise TactoolError(f"{info}: cannot read the dataset info: {err}") from err
    for sub in FINGERPRINT_DIRS:
        d = root / sub
        if not d.is_dir():
            continue
        for p in sorted(d.rglob("*")):
            if p.is_file():
                st = p.stat()
                h.update(f"{p.relative_to(root).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)


class LatentCache:
    """Per (dataset fingerprint, encoder key, episode, feature): frame indices -> latents."""

    def __init__(self, root: Path | str | None = None) -> None:
        self.root = Path(root).expanduser() if root is not None else default_dir()
        self.rejected: list[Path] = []  # files found unreadable and ignored (rewritten on the next put)

    def path(self, fingerprint: str, encoder_key: str, episode: int, feature: str) -> Path:
        return self.root / _safe(fingerprint) / _safe(encoder_key) / f"episode_{episode:06d}.{_safe(feature)}.npz"

    def get(self, fingerprint: str, encoder_key: str, episode: int, feature: str) -> tuple[I64, F32] | None:
        """(sorted frame indices, latents) stored, or None when there is no usable file."""
        p = self.path(fingerprint, encoder_key, episode, feature)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                idx = np.asarray(z["frame_index"], np.int64)
                lat = np.asarray(z["latents"], np.float32)
                keys = (str(z["fingerprint"]), str(z["encoder_key"]), str(z["feature"]))
        except Exception:  # any damage (truncation, bad zip, missing arrays) means: recompute
            self.rejected.append(p)
            return None
        ok = (keys == (fingerprint, encoder_key, feature) and idx.ndim == 1 and len(lat) == len(idx)
              and bool(np.all(np.diff(idx) > 0)) and bool(np.isfinite(lat).all()))
        if not ok:
            self.rejected.append(p)
            return None
        return idx, lat

    def put(self, fingerprint: str, encoder_key: str, episode: int, feature: str, frame_index: I64,
            latents: F32) -> None:
        """Merge these latents into the stored ones (new values win) and write atomically."""
        idx = np.asarray(frame_index, np.int64)
        lat = np.asarray(latents, np.float32)
        old = self.get(fingerprint, encoder_key, episode, feature)
        if old is not None and old[1].shape[1:] == lat.shape[1:]:
            keep = ~np.isin(old[0], idx)
            idx, lat = np.concatenate([old[0][keep], idx]), np.concatenate([old[1][keep], lat])
        order = np.argsort(idx, kind="stable")
        p = self.path(fingerprint, encoder_key, episode, feature)
        with atomic_open(p, "wb") as f:
            np.savez(f, frame_index=idx[order], latents=lat[order], fingerprint=np.str_(fingerprint),
                     encoder_key=np.str_(encoder_key), feature=np.str_(feature))
