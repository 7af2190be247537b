"""Where a dataset named by a repo id lives, resolved as lerobot resolves it: `root` when given, else
$HF_LEROBOT_HOME/<repo_id> (HF_LEROBOT_HOME defaults to $HF_HOME/lerobot), so `--repo-id` means the same
folder to tactool and to `lerobot-train --dataset.repo_id`. Nothing here reaches the Hub."""

from __future__ import annotations

import os
from pathlib import Path

from tactool.errors import DatasetError, one_line

LOCAL_NAMESPACE = "local"  # the repo id namespace of a dataset given by its folder only: local/<folder name>


def lerobot_home() -> Path:
    """lerobot.utils.constants.HF_LEROBOT_HOME, without importing lerobot (tests check they agree)."""
    from huggingface_hub.constants import HF_HOME

    return Path(os.getenv("HF_LEROBOT_HOME", Path(HF_HOME) / "lerobot")).expanduser()


def check_repo_id(repo_id: str) -> str:
    """USER/NAME (or ORG/NAME), checked the way huggingface_hub checks it; ValueError says what is wrong."""
    from huggingface_hub.utils import HFValidationError, validate_repo_id

    if repo_id.count("/") != 1 or not all(repo_id.split("/")):
        raise ValueError(f"--repo-id {repo_id!r}: give the repository as USER/NAME (or ORG/NAME)")
    try:
        validate_repo_id(repo_id)
    except HFValidationError as err:
        raise ValueError(f"--repo-id {repo_id!r}: {one_line(str(err), 200)}") from err
    return repo_id


def dataset_root(repo_id: str, root: Path | None = None) -> Path:
    """The folder of the dataset `repo_id`: `root` itself when given (as lerobot's root=), else under
    HF_LEROBOT_HOME."""
    return Path(root) if root is not None else lerobot_home() / check_repo_id(repo_id)


def resolve(path: Path | None, repo_id: str | None, root: Path | None) -> Path:
    """A read command's dataset: its path argument, or --repo-id (with --root); one of them must be given.
    A repo id without a local copy is an error that says where it was looked for (tactool stays offline)."""
    if path is not None:
        if repo_id is not None or root is not None:
            raise ValueError("give the dataset as a path or as --repo-id [--root], not both")
        return path
    if repo_id is None:
        if root is not None:
            return root
        raise ValueError("give the dataset: a folder, or --repo-id USER/NAME [--root FOLDER]")
    where = dataset_root(repo_id, root)
    if not (where / "meta" / "info.json").is_file():
        raise DatasetError(f"{repo_id}: no dataset at {where} (looked in {'--root' if root else 'HF_LEROBOT_HOME'}); "
                           f"download it with `hf download {repo_id} --repo-type dataset --local-dir "
                           f"{where}`, or give --root")
    return where


def repo_id_of(root: Path, recorded: str | None = None) -> str:
    """The dataset's repo id: the one it was converted with (`convert --repo-id`), else local/<folder>."""
    return recorded or f"{LOCAL_NAMESPACE}/{Path(root).name}"
