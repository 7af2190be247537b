"""Atomic file writes: every file tactool writes appears whole or not at all.

A file is written to a temporary name in its own folder, flushed to disk, and renamed over the target
(`os.replace` is atomic on POSIX within one filesystem), so a reader or a crash never sees a half-written
file. Libraries that write by path (parquet writers, torch.save, safetensors) get the temporary path.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

JsonStyle = Literal["tactool", "lerobot"]


def tmp_path(path: Path) -> Path:
    """A temporary name beside `path`, unique to this process, hidden, and never matched by `*.parquet`."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def default_mode() -> int:
    """The mode a new file gets under this process's umask (0o644 under the usual 022)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except OSError:
        pass
    return 0o644


def give_default_mode(root: Path) -> None:
    """Files under `root` that a library wrote through a private temporary file (mode 0600: lerobot's video
    concatenation) get the mode any new file gets, so other users of a shared dataset can read them."""
    mode = default_mode()
    for f in root.rglob("*"):
        if f.is_file() and not f.is_symlink() and (f.stat().st_mode & 0o777) != mode:
            f.chmod(mode)


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path to write `path` through; on success it is synced and renamed over `path`,
    on any error it is removed and `path` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path(path)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_open(path: Path | str, mode: Literal["w", "wb"] = "w") -> Iterator[IO[Any]]:
    """open() for writing, atomically: the file appears whole at `path` when the block ends."""
    with atomic_path(path) as tmp, open(tmp, mode, encoding=None if "b" in mode else "utf-8") as fh:
        yield fh


def write_bytes(path: Path | str, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def write_text(path: Path | str, text: str) -> None:
    with atomic_open(path, "w") as fh:
        fh.write(text)


def jsonable(x: Any) -> Any:
    """numpy arrays/scalars and paths -> plain JSON values, recursively."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def dumps_json(obj: Any, style: JsonStyle = "tactool") -> str:
    """tactool's JSON layout (indent 1, no NaN, newline at the end), or lerobot's (its write_json: indent 4,
    non-ASCII kept), so that files lerobot wrote keep their bytes where an edit leaves them alone."""
    if style == "lerobot":
        return json.dumps(obj, indent=4, ensure_ascii=False)
    return json.dumps(jsonable(obj), indent=1, allow_nan=False) + "\n"


def write_json(path: Path | str, obj: Any, style: JsonStyle = "tactool") -> None:
    write_text(path, dumps_json(obj, style))


def finite(x: Any) -> Any:
    """NaN/inf -> None, recursively: JSON has no NaN."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, float | np.floating) and not np.isfinite(float(x)):
        return None
    return x


def sha256_of(path: Path) -> tuple[int, str]:
    """(size, sha256) of a file, or of a folder's files (a ROS2 bag) in name order, their names included."""
    import hashlib

    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    size = 0
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with f.open("rb") as fh:
            while chunk := fh.read(1 << 22):
                h.update(chunk)
                size += len(chunk)
    return size, h.hexdigest()
