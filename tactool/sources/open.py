"""Which format a path is, opening it, and finding logs under folders."""

from __future__ import annotations

from pathlib import Path

import yaml

from tactool.errors import SourceError
from tactool.sources.base import LogSource
from tactool.sources.folder import FolderSource, is_folder_log
from tactool.sources.hdf5 import HDF5_MAGIC, Hdf5Source
from tactool.sources.mcap import MCAP_MAGIC, McapSource
from tactool.sources.rosbag import RosbagSource

FORMATS = ("rosbag1", "rosbag2-sqlite3", "rosbag2-mcap", "mcap", "folder", "hdf5")
_ROSBAG_MAGIC = b"#ROSBAG V"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_STORAGE = {"sqlite3": "rosbag2-sqlite3", "mcap": "rosbag2-mcap"}
LOG_SUFFIXES = (".bag", ".mcap", ".db3", ".hdf5", ".h5")


def _rosbag2_folder(path: Path) -> str:
    meta = path / "metadata.yaml"
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        storage = str(info.get("storage_identifier", ""))
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as err:
        raise SourceError(meta, f"not a rosbag2 metadata file: {err}") from err
    if storage not in _STORAGE:
        raise SourceError(meta, f"rosbag2 storage {storage!r} is not supported (supported: sqlite3, mcap)")
    return _STORAGE[storage]


def detect_format(path: Path) -> str:
    """One of FORMATS, from the content (magic bytes, metadata.yaml), not from the name alone."""
    path = Path(path)
    if not path.exists():
        raise SourceError(path, "no such file or folder")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return _rosbag2_folder(path)
        if is_folder_log(path):
            return "folder"
        raise SourceError(path, "not a log: no metadata.yaml (rosbag2) and no folder-format content "
                          "(episode.json, robot_state.csv, <stream>/timestamps.csv, ...)")
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise SourceError(path, f"cannot read: {err}") from err
    if not head:
        raise SourceError(path, "empty file (0 bytes)")
    if head.startswith(_ROSBAG_MAGIC):
        if not head.startswith(b"#ROSBAG V2.0"):
            raise SourceError(path, f"ROS1 bag version {head[9:12].decode(errors='replace')} is not supported "
                              "(only 2.0)")
        return "rosbag1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(_SQLITE_MAGIC):
        return "rosbag2-sqlite3"
    if head.startswith(HDF5_MAGIC):
        return "hdf5"
    raise SourceError(path, f"unknown log format (starts with {head[:8]!r}); expected a ROS1 bag, ROS2 bag "
                      "(folder or .db3), MCAP file, Dream-Tac HDF5 episode or a tactool folder")


def open_log(path: Path) -> LogSource:
    """An unopened source for `path`; use it as a context manager."""
    path = Path(path)
    fmt = detect_format(path)
    if fmt == "mcap":
        return McapSource(path)
    if fmt == "folder":
        return FolderSource(path)
    if fmt == "hdf5":
        return Hdf5Source(path)
    return RosbagSource(path, fmt)


def _walk(folder: Path, out: list[Path]) -> None:
    try:
        entries = sorted(folder.iterdir())
    except OSError as err:
        raise SourceError(folder, f"cannot list folder: {err}") from err
    for entry in entries:
        if entry.is_dir():
            if (entry / "metadata.yaml").is_file() or is_folder_log(entry):
                out.append(entry)  # a rosbag2 folder's storage files are part of it, not logs of their own
            else:
                _walk(entry, out)
        elif entry.suffix in LOG_SUFFIXES:
            out.append(entry)  # listed even when damaged, so that opening it reports why


def find_logs(paths: list[Path]) -> list[Path]:
    """Logs named by `paths`: a path that is a log is one log; other folders are searched recursively.
    Sorted, without duplicates. A named path that is neither a log nor a folder is an error; one that only
    looks like a log (an empty .bag, a rosbag2 folder with a broken metadata.yaml) is listed as a folder
    search would list it, so that converting it rejects that log alone, with the reason."""
    found: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise SourceError(path, "no such file or folder")
        rosbag2 = path.is_dir() and (path / "metadata.yaml").is_file()
        if path.is_dir() and not (rosbag2 or is_folder_log(path)):
            _walk(path, found)
        else:
            if not (rosbag2 or (path.is_file() and path.suffix in LOG_SUFFIXES)):
                detect_format(path)  # raises with the reason when it is not a log
            found.append(path)
    unique = {p.resolve(): p for p in found}
    return sorted(unique.values(), key=lambda p: str(p.resolve()))
