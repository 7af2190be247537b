"""Publishing datasets: every tool builds beside its target in a staging folder of its own and never deletes
another tool's, above all the finished shards of an interrupted conversion that --resume needs; atomic file
writes leave the old file or the new one."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tactool.cli import app
from tactool.convert import ConvertOptions, convert
from tactool.dataset import layout
from tactool.dataset.publish import building
from tactool.dataset.staging import staging_dir
from tactool.errors import DatasetError, Interrupted
from tactool.files import atomic_path, write_json

runner = CliRunner()


class _StopAfter:
    """A convert progress that interrupts (as Ctrl-C does) when the given log starts."""

    def __init__(self, at: int) -> None:
        self.at = at

    def log_started(self, path: Path, index: int, total: int, frames: int) -> None:
        if index == self.at:
            raise KeyboardInterrupt

    def frame_done(self, done: int) -> None:
        pass

    def log_finished(self, path: Path, error: str | None) -> None:
        pass


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _ok(*args: str) -> None:
    r = runner.invoke(app, [*args])
    assert r.exit_code == 0, r.output


def test_tools_keep_an_interrupted_conversions_shards(small_logs: list[Path], lossless_dataset: Path,
                                                     tmp_path: Path) -> None:
    out = tmp_path / "ds"
    with pytest.raises(Interrupted, match="--resume"):
        convert(small_logs[:3], out, ConvertOptions(), progress=_StopAfter(2))
    stage = staging_dir(out)
    kept = _tree(stage)
    assert len(list((stage / "shards").glob("[!.]*"))) == 2 and not out.exists()

    # Each of these writes the very target the interrupted conversion was writing.
    _ok("gate", "apply", str(lossless_dataset), "--out", str(out), "-q")
    assert _tree(stage) == kept
    _ok("gate", "apply", str(out), "--in-place", "--m", "0.003", "-q")
    assert _tree(stage) == kept
    _ok("curate", "filter", str(out), "--in-place", "--episodes", "0,1")
    assert _tree(stage) == kept
    copy = shutil.copytree(lossless_dataset, tmp_path / "inputs" / "copy")
    _ok("curate", "merge", str(lossless_dataset), str(copy), "--out", str(out), "--overwrite")
    assert _tree(stage) == kept
    _ok("export", "folder", str(lossless_dataset), "--out", str(out), "--overwrite", "--episodes", "0", "-q")
    assert _tree(stage) == kept
    for backup in tmp_path.glob("ds.backup-*"):
        shutil.rmtree(backup)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ds.tactool-partial", "ds", "inputs"]

    # ...and the conversion still resumes from its shards.
    shutil.rmtree(out)
    res = convert(small_logs[:3], out, ConvertOptions(resume=True))
    assert res.resumed == 2 and len(res.episodes) == 3 and not stage.exists()


def test_staging_names_are_per_tool(tmp_path: Path) -> None:
    target = tmp_path / "ds"
    names = {layout.staging_dir(target, t).name for t in layout.STAGING_TOOLS}
    assert len(names) == len(layout.STAGING_TOOLS)
    assert layout.staging_dir(target, "partial") == staging_dir(target)
    with pytest.raises(ValueError, match="unknown staging tool"):
        layout.staging_dir(target, "nope")


def test_building_publishes_or_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "out"
    other = layout.staging_dir(target, "partial")
    other.mkdir()
    (other / "keep").write_text("shard")
    with pytest.raises(RuntimeError), building(target, "export", "the export") as b:
        (b.staging / "half").write_text("x")
        raise RuntimeError("fails midway")
    assert not target.exists() and not layout.staging_dir(target, "export").exists()
    with building(target, "export", "the export") as b:
        (b.staging / "whole").write_text("y")
    assert (target / "whole").read_text() == "y"
    with building(target, "gate", "the edited dataset", in_place=True) as b:
        (b.staging / "new").write_text("z")
    assert b.backup is not None and (b.backup / "whole").is_file() and (target / "new").is_file()
    assert (other / "keep").read_text() == "shard"  # another tool's staging is never touched

    def denied(*_: object) -> None:
        raise PermissionError(13, "Permission denied")

    with pytest.raises(DatasetError, match=r"out2: cannot write the export: .*Permission denied"), \
            building(tmp_path / "out2", "export", "the export"):
        denied()


def test_atomic_writes_keep_the_old_file_on_error(tmp_path: Path) -> None:
    p = tmp_path / "a" / "doc.json"
    write_json(p, {"v": 1})
    with pytest.raises(ValueError):
        write_json(p, {"v": float("nan")})  # tactool's JSON refuses NaN: nothing is replaced
    assert p.read_text() == '{\n "v": 1\n}\n'
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError
    assert p.read_text() == '{\n "v": 1\n}\n' and sorted(x.name for x in p.parent.iterdir()) == ["doc.json"]
    write_json(p, {"ü": 1}, "lerobot")
    assert p.read_text(encoding="utf-8") == '{\n    "ü": 1\n}'
