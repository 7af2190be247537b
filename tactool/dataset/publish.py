"""The one way a tool writes a dataset: check the target, build the result in a staging folder of the tool's
own beside it (tactool.dataset.layout.staging_dir), and publish it by rename, so readers only ever see the
old dataset or the new one, and a failure leaves the target as it was and no staging folder behind.

`--in-place` keeps the original as NAME.backup-<time>. An OSError anywhere becomes one DatasetError line
naming the target. convert's resumable staging (tactool.dataset.staging) publishes with the same
`replace_dir`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from tactool.dataset import layout
from tactool.errors import DatasetError

# files hardlinked rather than copied: never rewritten in place by any tactool tool
LINK_DIRS = (layout.VIDEOS_DIR, layout.IMAGES_DIR)
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff"}


def check_target(src: Path, out: Path | None, *, in_place: bool, overwrite: bool) -> Path:
    """Where a tool reading the dataset `src` writes: `src` itself (`in_place`) or `out`, which must lie
    outside `src`, must not contain it, and must not exist unless `overwrite`."""
    if not (src / layout.INFO).is_file():
        raise DatasetError(f"{src}: not a LeRobot dataset (no {layout.INFO})")
    if in_place:
        if out is not None:
            raise DatasetError(f"{src}: give either an output folder or in_place, not both")
        return src
    if out is None:
        raise DatasetError(f"{src}: no output folder given (or use in_place)")
    out = Path(out)
    s, o = src.resolve(), out.resolve()
    if o == s or s in o.parents:
        raise DatasetError(f"{out}: the output must be outside the source dataset {src}")
    if o in s.parents:
        raise DatasetError(f"{out}: the output would contain (and replace) the source dataset {src}")
    if (out.exists() or out.is_symlink()) and not overwrite:
        raise DatasetError(f"{out} already exists (use --overwrite to replace it)")
    return out


def remove(path: Path) -> None:
    """Delete a file, link or folder (not what a link points to); nothing if it is not there."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def replace_dir(new: Path, target: Path, aside: Path, between: Callable[[], None] | None = None) -> bool:
    """Rename `new` to `target`; an existing target is renamed to `aside` first (the caller deletes it).
    `between` runs between the two renames (crash tests). Returns whether a target was moved aside."""
    moved = False
    if target.exists() or target.is_symlink():
        remove(aside)
        target.rename(aside)
        moved = True
    if between is not None:
        between()
    new.rename(target)
    return moved


def backup_name(target: Path) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    backup = target.parent / f"{target.name}.backup-{stamp}"
    k = 1
    while backup.exists():
        backup = target.parent / f"{target.name}.backup-{stamp}-{k}"
        k += 1
    return backup


def publish(staging: Path, target: Path, tool: str, *, in_place: bool = False) -> Path | None:
    """Rename the finished `staging` folder into place; returns the backup folder of an in-place edit."""
    if in_place:
        backup = backup_name(target)
        target.rename(backup)
        try:
            staging.rename(target)
        except OSError:
            backup.rename(target)
            raise
        return backup
    aside = layout.aside_dir(target, tool)
    if replace_dir(staging, target, aside):
        remove(aside)
    return None


@dataclass
class Build:
    target: Path
    staging: Path
    backup: Path | None = None  # set when an in-place build is published


@contextmanager
def building(target: Path, tool: str, what: str, *, in_place: bool = False, create: bool = True) -> Iterator[Build]:
    """A fresh staging folder of `tool` for `target`, published when the block ends without an error and
    removed otherwise. `what` names the result in the error line ("the curated dataset"). `create` False
    leaves the folder to be created by the block (lerobot's aggregate_datasets refuses an existing one)."""
    staging = layout.staging_dir(target, tool)
    remove(staging)  # this tool's own, left by a run that died: it was never published
    target.parent.mkdir(parents=True, exist_ok=True)
    build = Build(target, staging)
    try:
        if create:
            staging.mkdir()
        yield build
        build.backup = publish(staging, target, tool, in_place=in_place)
    except BaseException as err:
        shutil.rmtree(staging, ignore_errors=True)
        if isinstance(err, OSError):
            raise DatasetError(f"{target}: cannot write {what}: {err}") from err
        raise


def copy_tree(src: Path, dst: Path, skip: set[str]) -> tuple[int, int]:
    """Copy `src` into `dst` except the relative posix paths in `skip` (the caller writes those anew);
    videos and images hardlinked where the filesystem allows. Returns (linked, copied)."""
    linked = copied = 0
    for dirpath, dirnames, filenames in os.walk(src):
        d = Path(dirpath)
        rel_dir = d.relative_to(src)
        (dst / rel_dir).mkdir(parents=True, exist_ok=True)
        for name in dirnames + filenames:
            s = d / name
            rel = (rel_dir / name).as_posix()
            t = dst / rel_dir / name
            if rel in skip:
                continue  # written anew: never through a link
            if s.is_symlink():
                os.symlink(os.readlink(s), t)
                copied += 1
                continue
            if name in dirnames:
                continue
            if rel.split("/", 1)[0] in LINK_DIRS or s.suffix.lower() in IMAGE_SUFFIXES:
                try:
                    os.link(s, t)
                    linked += 1
                    continue
                except OSError:
                    pass  # another filesystem, or one without hardlinks: copy
            shutil.copy2(s, t)
            copied += 1
        dirnames[:] = [n for n in dirnames if not (d / n).is_symlink()]
    return linked, copied
