"""The staging folder that makes a conversion crash-safe and resumable.

Every finished episode is kept as a complete single-episode LeRobot dataset (a "shard"), named by the
sha256 of its log. Only when all logs are done are the shards merged, with lerobot's aggregate_datasets,
into the final dataset, which is then renamed into place. A run killed at any moment (SIGKILL included)
therefore leaves the previous state of the target untouched and every finished episode on disk; `--resume`
reuses the shards whose log hashes match and converts the rest.

Layout of `.NAME.tactool-partial/` beside the target NAME:

    job.json           the options the shards were made with; a resume must use the same
    shards/<sha256>/   one finished episode each, with meta/tactool/shard.json
    shards/.tmp-*/     the episode being written (discarded by the next run)
    final/             the merged dataset being built (discarded by the next run unless READY exists)
    READY              final/ is complete: only the renames remain
    previous/          the dataset being replaced (--append/--overwrite) until the new one is in place
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path
from typing import Any

from tactool.dataset import layout
from tactool.dataset.layout import SHARD_META
from tactool.dataset.publish import replace_dir
from tactool.dataset.settings import differences
from tactool.errors import DatasetError
from tactool.files import write_text

_KILL_ENV = "TACTOOL_KILL_AT"  # "point" or "point:N": SIGKILL the process there (crash tests)
_hits: dict[str, int] = {}


def failpoint(name: str) -> None:
    """Die at a named moment of the conversion when TACTOOL_KILL_AT asks for it, so tests can land a kill in
    windows too short to hit by timing (between two renames, for instance)."""
    want = os.environ.get(_KILL_ENV)
    if not want:
        return
    point, _, nth = want.partition(":")
    if point != name:
        return
    _hits[name] = _hits.get(name, 0) + 1
    if _hits[name] >= int(nth or 1):
        os.kill(os.getpid(), signal.SIGKILL)


def staging_dir(out: Path) -> Path:
    """convert's staging folder for `out` (the other tools have their own: layout.staging_dir)."""
    return layout.staging_dir(out, "partial")


def cleanup_published(out: Path) -> bool:
    """Remove the staging folder of a run killed after publishing (only the clean-up was left); True if so."""
    root = staging_dir(out)
    if (root / "READY").exists() and not (root / "final").exists():
        shutil.rmtree(root)
        return True
    return False


class Staging:
    """The staging folder of one target dataset: recovery of an interrupted run, shards, publishing."""

    def __init__(self, out: Path, job: dict[str, Any], *, resume: bool, overwrite: bool) -> None:
        self.out = out
        self.root = staging_dir(out)
        self.shards = self.root / "shards"
        self.final = self.root / "final"
        self._recover(job, resume=resume, overwrite=overwrite)
        self.shards.mkdir(parents=True, exist_ok=True)
        write_text(self.root / "job.json", json.dumps(job, indent=1, sort_keys=True) + "\n")

    @classmethod
    def attach(cls, out: Path) -> Staging:
        """The staging folder of `out` that another process set up (and recovered), for a worker process
        that only writes shards into it (`convert --workers`)."""
        stage = cls.__new__(cls)
        stage.out = out
        stage.root = staging_dir(out)
        stage.shards = stage.root / "shards"
        stage.final = stage.root / "final"
        if not stage.shards.is_dir():
            raise DatasetError(f"{stage.root}: no staging folder to write shards into")
        return stage

    def _recover(self, job: dict[str, Any], *, resume: bool, overwrite: bool) -> None:
        root = self.root
        if not root.exists() or cleanup_published(self.out):
            return
        if overwrite and not resume:
            self._restore_previous()
            shutil.rmtree(root)
            return
        staged = self.staged()
        if not resume:
            if staged or (root / "previous").exists():
                raise DatasetError(
                    f"{self.out}: an interrupted conversion left {len(staged)} finished episode(s) in {root}; "
                    "run the same command with --resume to finish it, or with --overwrite to start over")
            shutil.rmtree(root)  # nothing of value: an empty staging folder
            return
        old = json.loads((root / "job.json").read_text()) if (root / "job.json").exists() else job
        if old != job:
            raise DatasetError(f"{self.out}: --resume: the staged episodes in {root} were converted with other "
                               f"options ({'; '.join(differences(old, job))}); use the same options, or --overwrite "
                               "to start over")
        if (root / "READY").exists():
            return  # the merged dataset is complete: publish() finishes the renames
        self._restore_previous()
        for tmp in self.shards.glob(".tmp-*"):
            shutil.rmtree(tmp)
        shutil.rmtree(self.final, ignore_errors=True)

    def _restore_previous(self) -> None:
        """A kill between the two renames of publish() left the old dataset in previous/: put it back."""
        prev = self.root / "previous"
        if prev.exists() and not self.out.exists():
            prev.rename(self.out)

    @property
    def ready(self) -> bool:
        return (self.root / "READY").exists() and self.final.exists()

    def staged(self) -> dict[str, dict[str, Any]]:
        """sha256 -> shard.json of every finished shard."""
        found: dict[str, dict[str, Any]] = {}
        if self.shards.is_dir():
            for d in sorted(self.shards.iterdir()):
                meta = d / SHARD_META
                if not d.name.startswith(".") and meta.is_file():
                    found[d.name] = json.loads(meta.read_text())
        return found

    def new_tmp(self) -> Path:
        tmp = self.shards / f".tmp-{os.getpid()}-{len(list(self.shards.iterdir()))}"
        shutil.rmtree(tmp, ignore_errors=True)
        return tmp

    def keep_shard(self, tmp: Path, sha: str) -> Path:
        """Move a finished episode into place under its log's hash (an identical log's shard is reused)."""
        failpoint("shard-written")
        dst = self.shards / sha
        if dst.exists():
            shutil.rmtree(tmp)
        else:
            try:
                tmp.rename(dst)
            except OSError:
                if not (dst / SHARD_META).is_file():
                    raise
                shutil.rmtree(tmp)  # a worker process kept the same log's shard a moment ago
        failpoint("shard-kept")
        return dst

    def mark_ready(self) -> None:
        failpoint("merged")
        write_text(self.root / "READY", "")

    def publish(self) -> Path:
        """final/ -> the target; an existing target goes to previous/ first and is deleted with the staging."""
        replace_dir(self.final, self.out, self.root / "previous", between=lambda: failpoint("swapped"))
        failpoint("published")
        shutil.rmtree(self.root)
        return self.out

    def discard_work(self) -> None:
        """After a failure: drop what is unfinished; keep finished shards for --resume, or all if none."""
        for tmp in self.shards.glob(".tmp-*"):
            shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(self.final, ignore_errors=True)
        (self.root / "READY").unlink(missing_ok=True)
        self._restore_previous()
        if not self.staged():
            shutil.rmtree(self.root, ignore_errors=True)
